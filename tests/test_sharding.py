"""rollout.batched spread over devices, for a collection and an evaluation sweep: the same seeds give the
same results on 1 and 2 (forced host) devices (identical outcomes; floats equal to ~1e-5, not bitwise, since the sharded program is compiled
apart), and repeated calls do not recompile. The evaluation function's own no-recompilation guard is in
test_train.py (``fn._cache_size() == 1``).

XLA's host device count is fixed when jax is imported, so the other device count runs in a subprocess
(this file run as a script); the pytest process uses whatever count conftest gave it.
"""

import os
import subprocess
import sys

import numpy as np

HORIZON, BATCH, CHUNK = 3, 4, 2  # 2 chunks: spread over 2 devices when there are 2


def compute():
    """Teleoperated collection through rollout.batched on a tiny Lift config, called twice; and a tiny
    evaluation sweep (2 gain values x 2 environments) of a random policy, which goes through the same
    function."""
    import jax
    import jax.numpy as jnp

    from wavejax import data, operators, policy, sweep, tasks
    from wavejax.policy import PolicyConfig

    task = tasks.make("lift", arch="WA", horizon=HORIZON)
    p = task.default_params()
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(7), i))(jnp.arange(BATCH))
    collect = data.collect_batch_fn(task, p, operators.make("lift"), CHUNK)
    scripts = data.live_scripts(BATCH, HORIZON)
    collect(keys, scripts)
    ts, recs = collect(keys, scripts)

    flat = jax.tree_util.tree_flatten_with_path(recs)[0]
    out = {"rec/" + "/".join(str(getattr(k, "key", k)) for k in path): np.asarray(leaf) for path, leaf in flat}
    out.update({"qpos": np.asarray(ts.data.qpos), "success": np.asarray(ts.success), "t": np.asarray(ts.t),
                "cache_size": np.asarray(collect._cache_size()),
                "devices": np.asarray(jax.local_device_count()),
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
    for k in ("success", "t", "rec/valid", "rec/success", "rec/nan", "sweep/successes"):
        np.testing.assert_array_equal(mine[k], theirs[k], err_msg=k)  # same seeds -> same outcomes
    for k in mine:
        if k not in ("devices", "collect_shards"):
            # Not bitwise: the sharded program is compiled apart and may fuse differently.
            np.testing.assert_allclose(mine[k], theirs[k], rtol=1e-4, atol=1e-5, err_msg=k)
    assert int(mine["cache_size"]) == 1 and int(theirs["cache_size"]) == 1  # no recompilation on repeat

if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from wavejax.cli import set_xla_flags

    set_xla_flags()
    import jax

    jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
    np.savez(sys.argv[1], **compute())
