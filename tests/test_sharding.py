"""Results do not depend on the device count. The same seeds give the same results on 1 and 2 (forced host)
devices for:

* ``rollout.batched`` spread over devices, in a collection and in an evaluation sweep (identical outcomes;
  floats equal to ~1e-5, not bitwise, since the sharded program is compiled apart), and repeated calls do
  not recompile (slow, opt-in: the default run spreads rollouts over 2 devices in every collection and
  evaluation, but does not compare them with 1);
* data-parallel training: epochs of ``train.make_epoch_fn`` with dropout, and a vmapped ``scan.scan``
  (params and losses equal up to float reduction order), and repeated epochs do not recompile.

The evaluation function's own no-recompilation guard is in test_evaluate.py and test_train.py
(``fn._cache_size() == 1``).

XLA's host device count is fixed when jax is imported, so the other device count runs in a subprocess
(this file run as a script); the pytest process uses whatever count conftest gave it. The subprocess is
started first and runs alongside the pytest process's own share: nearly all of the time is tracing and
compiling, one core each.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HORIZON, BATCH, CHUNK = 3, 4, 2  # 2 chunks: spread over 2 devices when there are 2
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def rollouts() -> dict:
    """Teleoperated collection through rollout.batched on a tiny Lift config, called twice; and a tiny
    evaluation sweep (2 gain values x 2 environments) of a random policy, which goes through the same
    function."""
    import jax
    import jax.numpy as jnp

    from wavejax import collect, policy, sweep, tasks
    from wavejax.policy import PolicyConfig

    task = tasks.make("lift", arch="WA", horizon=HORIZON)
    p = task.default_params()
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(7), i))(jnp.arange(BATCH))
    collect = collect.collect_batch_fn(task, p, tasks.operator("lift"), CHUNK)
    scripts = collect.live_scripts(BATCH, HORIZON)
    collect(keys, scripts)
    ts, recs = collect(keys, scripts)

    out = _flat("rec", recs)
    out.update({"qpos": np.asarray(ts.data.qpos), "success": np.asarray(ts.success), "t": np.asarray(ts.t),
                "cache_size": np.asarray(collect._cache_size()),
                "collect_shards": np.asarray(len(ts.data.qpos.sharding.device_set))})

    keys_obs = policy.obs_keys_for(task, "WA")
    pcfg = PolicyConfig(layers=1, heads=2, embed=16, hidden=32, context=4, dropout=0.0, obs_keys=keys_obs)
    obs = jax.eval_shape(task.reset, p, jax.random.key(0)).obs
    obs_dim = sum(int(np.prod(obs[k].shape)) for k in keys_obs)
    norm = policy.identity_norm(obs_dim, 7) | {"act_std": jnp.full(7, 3.0)}  # so the policy moves the arm
    pp = policy.init(pcfg, jax.random.key(1), obs_dim, norm)
    cfg = sweep.SweepConfig(axes=(("gains.b", (75.0, 150.0)),), seeds=1, envs=2, chunk=2, horizon=HORIZON)
    res = sweep.run(task, pcfg, [pp], cfg, record=lambda ts: ts.data.qpos)
    out["sweep/qpos"] = np.asarray(res["recorded"])
    out["sweep/successes"] = np.asarray([r["successes"] for r in res["rows"]])
    return out


def training(workdir: Path) -> dict:
    """Two epochs of 3 steps (batch 8, dropout 0.1) on a synthetic Lift dataset, data-parallel over every
    local device (``TrainConfig.schedule.devices = 0``), and one epoch of a 2-member scan."""
    import jax

    from wavejax import config, data, optim, parallel, policy, scan, train
    from wavejax.policy import PolicyConfig
    from wavejax.train import TrainConfig

    rng = np.random.default_rng(0)
    N, T = 6, 8  # 6 demos of 8 steps: 5 train (40 windows), 1 validation
    dims = {"ee_pos": 3, "ee_quat": 4, "gripper_qpos": 2, "cube_pos": 3, "cube_quat": 4, "cube_yaw_error": 1, "gripper_to_cube": 3,
            "prev_u": 6, "prev_v": 6, "prev_xd_r": 6}
    arrays = {f"obs/{k}": rng.normal(size=(N, T, d)).astype(np.float32) for k, d in dims.items()}
    arrays["u"] = np.tanh(arrays["obs/ee_pos"] @ rng.normal(size=(3, 6))).astype(np.float32)
    arrays["gripper"] = np.sign(arrays["obs/cube_pos"][..., 0]).astype(np.float32)
    for k in ("v", "xd_e", "xd_r"):
        arrays[k] = np.zeros((N, T, 6), np.float32)
    arrays["u_ticks"] = np.zeros((N, T, 25, 6), np.float32)
    arrays["length"] = np.full(N, T, np.int32)
    ds = data.save(workdir / "ds", arrays, {"task": "lift"})

    tcfg = config.replace(TrainConfig(), dataset=str(ds), out="", epochs=1, batch=8, passes=0.6,
                          lr_max=3e-3, lr_min=3e-4, period_epochs=2, eval_envs=0, val_fraction=0.2, seed=0)
    pcfg = PolicyConfig(layers=1, heads=2, embed=16, hidden=32, context=4, dropout=0.1)
    _, _, pcfg, seq, _, norm, _ = train.prepare(tcfg, pcfg)
    params = policy.init(pcfg, jax.random.key(3), int(seq.obs.shape[-1]), norm)
    params, opt = parallel.replicate((params, optim.init(params)), train.data_mesh(tcfg))
    plan = train.epoch_plan(tcfg, pcfg, seq)
    epoch = train.make_epoch_fn(pcfg, tcfg, seq, plan)
    losses = []
    for e in range(2):
        params, opt, m = epoch(params, opt, jax.random.key(e))
        losses.append(m["loss"])
    out = _flat("train/params", params) | {
        "train/loss": np.asarray(losses), "train/steps": np.asarray(plan.steps),
        "train/cache_size": np.asarray(epoch._cache_size()),
        "train/shards": np.asarray(len(jax.tree.leaves(params)[0].sharding.device_set))}

    s = scan.scan(tcfg, pcfg, [{"seed": 0}, {"seed": 1, "lr_max": 1e-3, "dropout": 0.2}])
    out["scan/loss"] = np.asarray([m["loss"] for m in s["members"]])
    out["scan/val_loss"] = np.asarray([m["val_loss"] for m in s["members"]])
    return out | _flat("scan/params", s["params"])


def _flat(prefix, tree) -> dict:
    import jax

    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {prefix + "/" + "/".join(str(getattr(k, "key", k)) for k in path): np.asarray(leaf) for path, leaf in flat}


PARTS = {"rollouts": lambda workdir: rollouts(), "training": training}


def compute(workdir: Path, part: str) -> dict:
    import jax

    workdir.mkdir(parents=True, exist_ok=True)
    return PARTS[part](workdir) | {"devices": np.asarray(jax.local_device_count())}


def both_device_counts(tmp_path: Path, part: str) -> tuple[dict, dict]:
    """``part`` computed here and, alongside, in a subprocess with the other device count: (1 device,
    2 or more devices)."""
    import jax

    other = 1 if jax.local_device_count() > 1 else 2
    env = dict(os.environ, WAVEJAX_CPU_DEVICES=str(other))
    env.pop("XLA_FLAGS", None)
    proc = subprocess.Popen([sys.executable, __file__, str(tmp_path / "other"), part], env=env, cwd=ROOT)
    try:
        mine = compute(tmp_path / "mine", part)
        assert proc.wait(timeout=600) == 0, "the subprocess failed"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    theirs = dict(np.load(tmp_path / "other" / "out.npz"))
    assert mine.keys() == theirs.keys()
    one, many = (mine, theirs) if int(mine["devices"]) == 1 else (theirs, mine)
    assert int(one["devices"]) == 1 and int(many["devices"]) >= 2
    return one, many


def test_training_on_one_and_two_devices_agrees_and_does_not_recompile(tmp_path):
    one, many = both_device_counts(tmp_path, "training")
    assert int(one["train/shards"]) == 1 and int(many["train/shards"]) >= 2, "training was not data-parallel"
    np.testing.assert_array_equal(one["train/steps"], many["train/steps"])
    for k in sorted(set(one) - {"devices", "train/shards", "train/steps", "train/cache_size"}):
        # Data-parallel training sums the gradient over devices: equal up to float reduction order.
        np.testing.assert_allclose(one[k], many[k], rtol=1e-5, atol=2e-6, err_msg=k)
    for r in (one, many):  # no recompilation on repeat
        assert int(r["train/cache_size"]) == 1


@pytest.mark.slow  # two MJX collections and two sweeps compiled, one pair per process: about 7 minutes
def test_rollouts_on_one_and_two_devices_agree_and_do_not_recompile(tmp_path):
    one, many = both_device_counts(tmp_path, "rollouts")
    assert int(many["collect_shards"]) == 2, "the batch was not spread over both devices"
    for k in ("success", "t", "rec/valid", "rec/success", "rec/nan", "sweep/successes"):
        np.testing.assert_array_equal(one[k], many[k], err_msg=k)  # same seeds -> same outcomes
    for k in sorted(set(one) - {"devices", "collect_shards", "cache_size"}):
        # Not bitwise: the sharded program is compiled apart and may fuse differently.
        np.testing.assert_allclose(one[k], many[k], rtol=1e-4, atol=1e-5, err_msg=k)
    for r in (one, many):  # no recompilation on repeat
        assert int(r["cache_size"]) == 1


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    import wavejax  # noqa: F401  (sets XLA's CPU flags before jax is imported)
    import jax

    jax.config.update("jax_compilation_cache_dir", os.path.join(ROOT, ".jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
    out = Path(sys.argv[1])
    np.savez(out / "out.npz", **compute(out, sys.argv[2]))
