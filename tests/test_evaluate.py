"""The evaluation protocol (wavejax.evaluate): a jitted evaluation is deterministic and compiles once, on
either physics backend (mujoco C by default, MJX too in the slow tier); the protocol's environments are
fixed by (seed, environment) alone; the summary keeps NaN episodes apart from failures; bad configs are
named."""

import jax
import numpy as np
import pytest

from wavejax import evaluate, policy, rollout


@pytest.mark.parametrize("backend", ["c", pytest.param("mjx", marks=pytest.mark.slow)])
def test_evaluation_is_deterministic_and_compiles_once(request, backend):
    task = request.getfixturevalue("lift_c" if backend == "c" else "lift_wa")
    keys = policy.obs_keys_for(task, task.arch.name)
    cfg = policy.PolicyConfig(arch="WA", obs_keys=keys, dropout=0.0, action_dim=7, layers=1, heads=2, embed=16,
                              hidden=16, context=4)
    params = policy.init(cfg, jax.random.key(1), sum(task.obs_spec()[k].shape[-1] for k in keys))
    ecfg = evaluate.EvalConfig(seeds=2, envs=3, horizon=3)
    fn = evaluate.make_eval_fn(task, task.default_params(), cfg, rollout.default_chunk(backend, 6), ecfg.horizon)
    a = evaluate.evaluate(task, cfg, params, ecfg, eval_fn=fn)
    b = evaluate.evaluate(task, cfg, params, ecfg, eval_fn=fn)
    assert fn._cache_size() == 1
    assert a["per_env_success"] == b["per_env_success"] and a["mean_reward"] == b["mean_reward"]
    assert a["rollouts"] == 6 and a["mean_steps"] == 3 and a["nan_episodes"] == 0 and a["backend"] == backend


def test_the_environments_are_fixed_by_seed_and_index():
    """Environment e of seed s is ``fold_in(fold_in(key(EVAL_ROOT), s), e)``, so more environments per seed
    keep the first ones; every environment's key differs."""
    keys = jax.random.key_data(evaluate.env_keys(2, 3))
    root = jax.random.key(evaluate.EVAL_ROOT)
    want = [jax.random.key_data(jax.random.fold_in(jax.random.fold_in(root, s), e)) for s in range(2) for e in range(3)]
    np.testing.assert_array_equal(keys, np.stack(want))
    more = jax.random.key_data(evaluate.env_keys(2, 5)).reshape(2, 5, -1)
    np.testing.assert_array_equal(more[:, :3], np.asarray(keys).reshape(2, 3, -1))
    assert len({tuple(k) for k in np.asarray(more).reshape(10, -1).tolist()}) == 10
    for bad in ({"seeds": 0}, {"envs": 2.5}, {"chunk": -1}, {"horizon": 0}):
        name, value = next(iter(bad.items()))
        with pytest.raises(ValueError, match=f"EvalConfig.{name} = {value!r}; must be an integer >= 1"):
            evaluate.EvalConfig(**bad)


def test_the_summary_keeps_nan_episodes_apart_from_failures():
    """2 seeds x 4 environments: a NaN episode is neither a success nor a failure, the per-seed means count
    it as no success, the sd is over seeds, and the mean reward leaves NaN episodes out."""
    success = np.array([1, 1, 0, 0, 1, 0, 0, 0], bool)
    nan = np.array([0, 0, 1, 0, 0, 0, 0, 1], bool)
    reward = np.array([1.0, 1.0, np.nan, 0.2, 1.0, 0.0, 0.4, 7.0])
    s = evaluate.summarize(success, nan, 2, 4, reward)
    assert s["per_seed"] == [0.5, 0.25] and s["mean"] == 0.375 and s["sd"] == pytest.approx(np.std([0.5, 0.25], ddof=1))
    assert (s["successes"], s["failures"], s["nan_episodes"]) == (3, 3, 2)
    assert s["mean_reward"] == pytest.approx(np.mean([1.0, 1.0, 0.2, 1.0, 0.0, 0.4]))
    assert s["per_env_success"] == [[1, 1, 0, 0], [1, 0, 0, 0]]
    one = evaluate.summarize(success[:4], np.ones(4, bool), 1, 4, reward[:4])
    assert np.isnan(one["sd"]) and np.isnan(one["mean_reward"]) and one["failures"] == 0
