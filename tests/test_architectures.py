"""Control architectures (wavejax.architectures): the registry is consistent with the controllers and the
observations; only architectures that learn the same thing are paired; and an architecture's label, the
20 Hz channel its policy learns, redoes a teleoperated demonstration open loop through its controller and
hold or ramp (WA by default, on the session's vmapped MJX step; MA in the slow tier)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import architectures, collect, controllers, tasks
from conftest import LIFT_OBS


def test_the_registry_is_consistent_with_the_controllers_and_observations():
    """Each architecture is registered under its name, runs a registered controller, learns a recorded
    channel (a wave ``u`` exactly when its controller takes waves) and observes its own previous label;
    the paper's four and the force-input variant are there, and an unknown name lists them."""
    assert set(architectures.ARCHITECTURES) == {"MA", "WA", "WA_OSC", "WA_INT", "WA_FORCE"}
    assert set(architectures.WAVE_CONTROLLERS) < set(controllers.CONTROLLERS)
    for name, a in architectures.ARCHITECTURES.items():
        assert a.name == name and architectures.get(name) is a
        assert a.controller in controllers.CONTROLLERS, name
        assert a.label in ("u", "xd_r") and (a.label == "u") == (a.controller in architectures.WAVE_CONTROLLERS)
        assert set(a.action_obs) <= set(LIFT_OBS) and f"prev_{a.label}" in a.action_obs, name
        # the slave a dataset for it is teleoperated through runs a wave controller
        assert architectures.get(architectures.teleop_arch(name)).controller in architectures.WAVE_CONTROLLERS
    assert [n for n, a in architectures.ARCHITECTURES.items() if a.interpolate] == ["MA", "WA_INT"]
    assert architectures.demo_controller("MA") is None and architectures.demo_controller("WA_OSC") == "wave_osc"
    with pytest.raises(ValueError, match=r"architecture = 'XX' is unknown; allowed: \['MA', 'WA', 'WA_FORCE'"):
        architectures.get("XX")


def test_same_training_pairs_only_architectures_that_learn_the_same_thing():
    assert architectures.same_training("WA", "WA_INT")  # held or ramped, the same label and demos
    assert not architectures.same_training("MA", "WA")  # another label
    assert not architectures.same_training("WA", "WA_OSC")  # demos through another slave
    assert architectures.teleop_arch("MA") == "WA" and architectures.teleop_arch("WA_OSC") == "WA_OSC"
    names = sorted(architectures.ARCHITECTURES)
    pairs = {(a, b) for a in names for b in names if architectures.same_training(a, b)}
    assert pairs == {(a, a) for a in names} | {("WA", "WA_INT"), ("WA_INT", "WA")}


# on the backend that collected them (mujoco C): MA compiles its own vmapped step, WA uses the session's
@pytest.mark.parametrize("arch", ["MA", "WA"])
def test_20hz_labels_replay_to_success(collected, lift_c, lift_c_vreset, lift_c_vstep, arch):
    # The labels a policy learns (means over each 20 Hz step) are enough to redo the demo open loop
    # through the architecture's own controller and hold/ramp: perfect imitation would succeed. (MA's ramp
    # lags the executed reference by half a step, so an occasional grasp slips: 7 of 8 seen.)
    _, (keys, ts, recs) = collected
    keep = np.flatnonzero(np.asarray(ts.success))[:8]  # 8: the width of the session's vmapped WA step
    arrays = collect.demo_arrays(recs, keep)
    if arch == "WA":
        reset, step, p = lift_c_vreset, lift_c_vstep, lift_c.default_params()
    else:
        task = tasks.make("lift", arch=arch, backend="c")
        reset, step, p = jax.jit(jax.vmap(task.reset)), jax.jit(jax.vmap(task.step)), task.default_params()
    label = architectures.get(arch).label
    acts = np.concatenate([arrays[label], arrays["gripper"][..., None]], -1)
    for i, L in enumerate(arrays["length"]):
        acts[i, L:, :6] = 0.0
        acts[i, L:, 6] = acts[i, L - 1, 6]

    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (len(keep),) + x.shape), p)
    # run_episode resets with the first of three keys split from the episode key
    s = reset(params, jax.vmap(lambda k: jax.random.split(k, 3)[0])(keys[keep]), jnp.arange(len(keep)))
    ee = []
    for t in range(acts.shape[1]):
        ee.append(s.obs["ee_pos"])
        s = step(params, s, jnp.asarray(acts[:, t]))
    assert np.asarray(s.success).mean() >= 0.85
    valid = np.arange(acts.shape[1])[None] < arrays["length"][:, None]
    err = np.linalg.norm(np.asarray(jnp.stack(ee, 1)) - arrays["obs/ee_pos"], axis=-1)[valid]
    assert np.median(err) < 1e-3, np.median(err)
