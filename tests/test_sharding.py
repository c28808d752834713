"""rollout.batched spread over devices: the same seeds give the same results on 1 and 2 (forced host)
devices, and repeated calls do not recompile.

XLA's host device count is fixed when jax is imported, so the other device count runs in a subprocess
(this file run as a script); the pytest process uses whatever count conftest gave it.
"""

import os
import subprocess
import sys

import numpy as np

HORIZON, BATCH, CHUNK = 3, 4, 2  # 2 chunks: spread over 2 devices when there are 2


def compute():
    """Teleoperated collection and a random policy's evaluation on a tiny Lift config, each called twice."""
    import jax
    import jax.numpy as jnp

    from wavejax import cli, data, evaluate, operators, policy, tasks

    task = tasks.make("lift", arch="WA", horizon=HORIZON)
    p = task.default_params()
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(7), i))(jnp.arange(BATCH))
    collect = data.collect_batch_fn(task, p, operators.make("lift"), CHUNK)
    scripts = data.live_scripts(BATCH, HORIZON)
    collect(keys, scripts)
    ts, recs = collect(keys, scripts)

    obs_keys = policy.obs_keys_for(task, "WA")
    pcfg = policy.PolicyConfig(arch="WA", obs_keys=obs_keys, dropout=0.0, **cli.MODEL_SIZES["cpu"])
    obs = jax.eval_shape(task.reset, p, jax.random.key(0)).obs
    pparams = policy.init(pcfg, jax.random.key(1), sum(obs[k].shape[-1] for k in obs_keys))
    cfg = evaluate.EvalConfig(seeds=2, envs=2, chunk=CHUNK, horizon=HORIZON)
    fn = evaluate.make_eval_fn(task, p, pcfg, cfg.chunk, cfg.horizon)
    first = evaluate.evaluate(task, pcfg, pparams, cfg, eval_fn=fn)
    again = evaluate.evaluate(task, pcfg, pparams, cfg, eval_fn=fn)
    success, nan, steps = fn(evaluate.env_keys(cfg.seeds, cfg.envs), pparams)
    flat = jax.tree_util.tree_flatten_with_path(recs)[0]
    out = {"rec/" + "/".join(str(getattr(k, "key", k)) for k in path): np.asarray(leaf) for path, leaf in flat}
    out.update({"qpos": np.asarray(ts.data.qpos), "success": np.asarray(ts.success),
                "eval_success": np.asarray(success), "eval_nan": np.asarray(nan), "eval_steps": np.asarray(steps),
                "eval_same": np.asarray(first["per_env_success"] == again["per_env_success"]),
                "cache_sizes": np.array([collect._cache_size(), fn._cache_size()]),
                "devices": np.asarray(jax.local_device_count()),
                "collect_shards": np.asarray(len(ts.data.qpos.sharding.device_set))})
    return out


def test_one_and_two_devices_agree_and_do_not_recompile(tmp_path):
    import jax

    mine = compute()
    here = jax.local_device_count()
    other = 1 if here > 1 else 2
    path = tmp_path / "other.npz"
    env = dict(os.environ, WAVEJAX_CPU_DEVICES=str(other))
    env.pop("XLA_FLAGS", None)
    subprocess.run([sys.executable, __file__, str(path)], env=env, check=True, timeout=600,
                   cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    theirs = dict(np.load(path))
    assert sorted({int(mine["devices"]), int(theirs["devices"])}) == [1, 2]
    two = mine if int(mine["devices"]) == 2 else theirs
    assert int(two["collect_shards"]) == 2, "the batch was not spread over both devices"
    assert mine.keys() == theirs.keys()
    for k in mine:
        if k not in ("devices", "collect_shards"):
            np.testing.assert_array_equal(mine[k], theirs[k], err_msg=k)
    np.testing.assert_array_equal(mine["cache_sizes"], [1, 1])  # repeated calls reuse one compilation
    assert bool(mine["eval_same"])


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from wavejax.cli import set_xla_flags

    set_xla_flags()
    import jax

    jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
    np.savez(sys.argv[1], **compute())
