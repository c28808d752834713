"""Wave teleoperation: the scripted operator, exact replay of recorded waves, and the dataset files."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import collect, data, tasks, teleop
from wavejax.tasks import operators
from conftest import BATCH

# The small quickstart notebook's collection (4 episodes in two chunks of 2): the replay test uses this layout,
# so it loads the notebook's compiled program from the persistent compilation cache.
SMALL_BATCH, SMALL_CHUNK = 4, 2


def _keys(start, n):
    """Collection keys of episodes start .. start + n - 1, as ``collect.collect(..., seed=0)`` and `collected`."""
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(start, start + n))


def test_operator_succeeds_on_95_percent_of_50_seeds(collected):
    _, (_, ts, _) = collected
    success, nan = np.asarray(ts.success), np.asarray(ts.nan)
    assert success.shape == (50,) and not nan.any()
    assert success.mean() >= 0.95, success.mean()


@pytest.fixture(scope="module")
def mjx_small(lift_wa):
    """4 teleoperated Lift episodes in MJX (two chunks of 2): (the program, (keys, final states, records))."""
    fn = collect.collect_batch_fn(lift_wa, lift_wa.default_params(), tasks.operator("lift"), SMALL_CHUNK)
    keys = _keys(0, SMALL_BATCH)
    ts, recs = fn(keys, collect.live_scripts(SMALL_BATCH, lift_wa.horizon))
    return fn, (keys, ts, jax.tree.map(np.asarray, recs))


def test_the_backends_collect_the_same_demonstrations(collected, mjx_small):
    """Collecting in mujoco C and in MJX gives each episode the same reset and operator keys, so the
    demonstrations are each other's to within the two engines' difference: here the same lengths and
    gripper commands, the hand and cube within 3 mm over the whole demo, the waves within 3% of their
    peak. The recorded labels are the tick-means of the per-tick waves."""
    _, (_, ts, recs) = collected
    _, (_, ts_m, recs_m) = mjx_small
    n = SMALL_BATCH
    assert np.asarray(ts.success)[:n].all() and np.asarray(ts_m.success).all()
    c = collect.demo_arrays(jax.tree.map(lambda x: np.asarray(x)[:n], recs), np.arange(n))
    mjx = collect.demo_arrays(recs_m, np.arange(n))
    np.testing.assert_array_equal(c["length"], mjx["length"])
    np.testing.assert_array_equal(c["gripper"], mjx["gripper"])
    for k in ("obs/ee_pos", "obs/cube_pos"):
        np.testing.assert_allclose(c[k], mjx[k], atol=3e-3, err_msg=k)
    for k in ("u", "v"):
        np.testing.assert_allclose(c[k], mjx[k], atol=0.03 * np.abs(mjx[k]).max(), err_msg=k)
    np.testing.assert_allclose(c["u"], c["u_ticks"].mean(2), atol=1e-5)


@pytest.mark.slow
def test_operator_succeeds_on_95_percent_of_100_seeds(lift_c, collected):
    fn, (_, ts, _) = collected
    more, _ = fn(_keys(50, 50), collect.live_scripts(50, lift_c.horizon))
    success = np.concatenate([np.asarray(ts.success), np.asarray(more.success)])
    nan = np.concatenate([np.asarray(ts.nan), np.asarray(more.nan)])
    assert success.shape == (100,) and not nan.any()
    assert success.mean() >= 0.95, success.mean()


def test_replay_reproduces_the_demo_bitwise_in_the_same_layout_and_closely_on_the_other_backend(
        lift_wa, lift_c, collected, mjx_small):
    """Replayed through the program that collected them (only the scripts differ), demonstrations come back
    bitwise, in MJX and in mujoco C. Replayed on the other backend, or in another layout, they still succeed,
    the hand within 2 mm of its recorded path."""
    fn, (keys, ts, recs) = mjx_small
    ts_r, recs_r = fn(keys, collect.replay_scripts(recs["u_ticks"], recs["gripper"], lift_wa.horizon))
    np.testing.assert_array_equal(ts_r.success, ts.success)
    for k in recs["obs"]:
        np.testing.assert_array_equal(recs_r["obs"][k], recs["obs"][k])
    np.testing.assert_array_equal(ts_r.data.qpos, ts.data.qpos)

    fn50, (keys50, ts50, recs50) = collected
    recs50 = jax.tree.map(np.asarray, recs50)
    ts_c, recs_c = fn50(keys50, collect.replay_scripts(recs50["u_ticks"], recs50["gripper"], lift_c.horizon))
    np.testing.assert_array_equal(ts_c.success, ts50.success)
    np.testing.assert_array_equal(np.asarray(recs_c["obs"]["ee_pos"]), recs50["obs"]["ee_pos"])
    np.testing.assert_array_equal(np.asarray(ts_c.data.qpos), np.asarray(ts50.data.qpos))

    # C's demonstrations (the 50-wide layout) replayed 4 at a time in MJX, and MJX's in mujoco C
    i = np.flatnonzero(np.asarray(ts50.success))[:SMALL_BATCH]
    arrays = collect.demo_arrays(jax.tree.map(lambda x: x[i], recs50), np.arange(len(i)))
    arrays["key"] = np.asarray(jax.random.key_data(keys50))[i]
    r = collect.replay(lift_wa, arrays, batch=SMALL_BATCH, fn=fn)
    assert r["succeeded"] == SMALL_BATCH and r["nan"] == 0 and r["max_ee_error"] < 2e-3, r
    arrays = collect.demo_arrays(recs, np.arange(SMALL_BATCH))
    arrays["key"] = np.asarray(jax.random.key_data(keys))
    r = collect.replay(lift_c, arrays, batch=BATCH, fn=fn50)
    assert r["succeeded"] == SMALL_BATCH and r["nan"] == 0 and r["max_ee_error"] < 2e-3, r

def test_lift_operator_descends_only_when_lined_up_and_turns_to_the_face():
    """The approach funnel (operators.lift_operator): just over the grasp point, the operator descends when
    the gripper is on a face of the cube and rises, turning towards the face, when it is 20° off."""
    from wavejax import spatial
    from wavejax.tasks.lift import Q_DOWN

    op = operators.lift_operator(hesitation=0.0)
    s = op.init(jax.random.key(0))
    cube = jnp.array([0.0, 0.0, 0.821])
    ee = cube + jnp.array([0.0, 0.0, 0.025])  # too high to close, under every approach height drawn
    s = s._replace(prev_ee=ee, timer=jnp.int32(30))  # at rest, the initial sideways offset decayed

    def command(yaw):
        quat = spatial.quat_mul(spatial.yaw_quat(jnp.float32(yaw)), Q_DOWN)
        s_q = s._replace(prev_quat=quat)
        obs = {"ee_pos": ee, "ee_quat": quat, "cube_pos": cube, "cube_quat": jnp.array([1.0, 0, 0, 0]),
               "gripper_to_cube": cube - ee}
        vel, grip, _ = op.step(s_q, obs, jax.random.key(1))
        return np.asarray(vel), float(grip)

    vel, grip = command(0.0)
    assert vel[2] < 0 and abs(vel[5]) < 0.2 and grip < 0  # lined up: down, still open
    vel, grip = command(np.radians(20.0))
    assert vel[2] > 0 and vel[5] < -0.2 and grip < 0      # 20° off: up, turning back
    vel, _ = command(np.radians(-20.0) + np.pi / 2)       # the next face is 20° the other way
    assert vel[2] > 0 and vel[5] > 0.2


def test_master_tracks_operator_velocity_in_free_space(lift_wa, lift_reset):
    # Through the matched channel the slave settles at the device velocity.
    p = lift_wa.default_params()
    s = lift_reset(p, jax.random.key(0))
    vel = jnp.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    source = teleop.master_source(teleop.MasterConfig().arrays(), p.gains.b, vel)
    adv = jax.jit(lambda s, ms: lift_wa.advance(p, s, -1.0, source, ms)[:2])
    ms = teleop.init_master()
    for _ in range(140):
        s, ms = adv(s, ms)
    x0 = s.obs["ee_pos"][0]
    for _ in range(20):
        s, ms = adv(s, ms)
    # Joint friction (about 1.3 N at the TCP) holds the slave behind while the springs wind up.
    assert 0.7 * 0.05 < float(s.obs["ee_pos"][0] - x0) < 1.05 * 0.05


def test_dataset_round_trip_and_bad_input(tmp_path, collected):
    keys, ts, recs = collected[1]
    keep = np.flatnonzero(np.asarray(ts.success))[:5]
    arrays = collect.demo_arrays(recs, keep)
    arrays["key"] = np.asarray(jax.random.key_data(keys))[keep]
    assert (arrays["length"] >= 1).all() and arrays["u_ticks"].shape[2:] == (25, 6)
    out = data.save(tmp_path / "ds", arrays, {"task": "lift"})
    loaded, manifest = data.load(out)
    assert manifest["task"] == "lift" and manifest["schema_version"] == data.SCHEMA_VERSION
    assert set(loaded) == set(arrays)
    for k in arrays:
        np.testing.assert_array_equal(loaded[k], arrays[k])
    # Each demo ends at its first success.
    last = arrays["obs/cube_pos"][np.arange(len(keep)), arrays["length"] - 1]
    assert (last[:, 2] < 0.84 + 0.01).all()

    with pytest.raises(data.DatasetError, match="missing file manifest.json"):
        data.load(tmp_path / "nowhere")
    npz = out / "demos.npz"
    blob = npz.read_bytes()
    npz.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(data.DatasetError, match="truncated"):
        data.load(out)
    npz.write_bytes(blob)
    m = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text(json.dumps(dict(m, schema_version=99)))
    with pytest.raises(data.DatasetError, match="schema_version = 99"):
        data.load(out)
    (out / "manifest.json").write_text("{not json")
    with pytest.raises(data.DatasetError, match="not valid JSON"):
        data.load(out)
    assert not list(out.glob("*.tmp"))


# MA compiles its own vmapped step (about 1.3 minutes); WA uses the session's
@pytest.mark.parametrize("arch", [pytest.param("MA", marks=pytest.mark.slow), "WA"])
def test_20hz_labels_replay_to_success(collected, lift_wa, lift_vreset, lift_vstep, arch):
    # The labels a policy learns (means over each 20 Hz step) are enough to redo the demo open loop
    # through the architecture's own controller and hold/ramp: perfect imitation would succeed. (MA's ramp
    # lags the executed reference by half a step, so an occasional grasp slips: 7 of 8 seen.)
    from wavejax import architectures

    _, (keys, ts, recs) = collected
    keep = np.flatnonzero(np.asarray(ts.success))[:8]  # 8: the width of the session's vmapped WA step
    arrays = collect.demo_arrays(recs, keep)
    if arch == "WA":
        reset, step, p = lift_vreset, lift_vstep, lift_wa.default_params()
    else:
        task = tasks.make("lift", arch=arch)
        reset, step, p = jax.jit(jax.vmap(task.reset)), jax.jit(jax.vmap(task.step)), task.default_params()
    label = architectures.get(arch).label
    acts = np.concatenate([arrays[label], arrays["gripper"][..., None]], -1)
    for i, L in enumerate(arrays["length"]):
        acts[i, L:, :6] = 0.0
        acts[i, L:, 6] = acts[i, L - 1, 6]

    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (len(keep),) + x.shape), p)
    # run_episode resets with the first of three keys split from the episode key
    s = reset(params, jax.vmap(lambda k: jax.random.split(k, 3)[0])(keys[keep]))
    ee = []
    for t in range(acts.shape[1]):
        ee.append(s.obs["ee_pos"])
        s = step(params, s, jnp.asarray(acts[:, t]))
    assert np.asarray(s.success).mean() >= 0.85
    valid = np.arange(acts.shape[1])[None] < arrays["length"][:, None]
    err = np.linalg.norm(np.asarray(jnp.stack(ee, 1)) - arrays["obs/ee_pos"], axis=-1)[valid]
    assert np.median(err) < 1e-3, np.median(err)
