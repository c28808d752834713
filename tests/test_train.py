"""Behaviour cloning (wavejax.train) on a small synthetic dataset: overfitting with the window and the stream
attention, length buckets, exact resume and the refusal of another config, the solver overrides and slave
controller a dataset carries, the policy's own previous action, the best checkpoint's ranking, a missing
observation named; then an end-to-end smoke run on teleoperated Lift demos through the evaluation protocol."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import checkpoint, collect, config, data, evaluate, optim, policy, train
from wavejax.train import TrainConfig
from conftest import SMALL, train_config

STREAM = dataclasses.replace(SMALL, attention="stream", context=3)


def test_tiny_overfit(synthetic, tmp_path):
    s = train.train(train_config(synthetic, tmp_path, epochs=60, eval_every=60, val_fraction=0.0), SMALL)
    losses = [r["loss"] for r in s["history"]]
    assert losses[-1] < 0.1 * losses[0] and losses[-1] < 0.08, losses[-1]


def test_the_stream_attention_trains_on_whole_demonstrations(synthetic, tmp_path):
    """With ``attention = "stream"`` an example is a whole demonstration, padded after its end; the net fits
    the synthetic labels as the window net does, and its checkpoint rebuilds it."""
    cfg = STREAM
    arrays, _ = data.load(synthetic)
    seq = data.sequences(arrays, ("ee_pos",), "WA", True)
    L = arrays["length"]
    np.testing.assert_array_equal(train.examples(cfg, seq), np.stack([np.arange(len(L)), L - 1], -1))
    obs, act, mask = data.episode(seq, 2)
    np.testing.assert_array_equal(mask, np.arange(obs.shape[0]) < L[2])
    np.testing.assert_array_equal(obs[:L[2]], arrays["obs/ee_pos"][2, :L[2]])
    np.testing.assert_array_equal(obs[L[2]:], 0.0)
    np.testing.assert_array_equal(act[:L[2], 6], arrays["gripper"][2, :L[2]])
    s = train.train(train_config(synthetic, tmp_path, epochs=60, eval_every=60, val_fraction=0.0, batch=2), cfg)
    losses = [r["loss"] for r in s["history"]]
    assert s["steps_per_epoch"] == 6                                   # 12 demonstrations, 2 a step
    assert losses[-1] < 0.1 * losses[0] and losses[-1] < 0.08, losses[-1]
    _, pcfg, params = config.load_policy(tmp_path / "run" / "last.ckpt")
    assert pcfg.attention == "stream" and "pos" not in params


def _branch_counts(jaxpr) -> list[int]:
    """How many branches each ``cond`` in ``jaxpr`` and the jaxprs nested in it has."""
    out = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "cond":
            out.append(len(eqn.params["branches"]))
        for v in eqn.params.values():
            for sub in v if isinstance(v, (tuple, list)) else [v]:
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    out += _branch_counts(inner)
    return out


def test_length_buckets_cut_the_padding_and_not_the_loss(synthetic, tmp_path):
    """``length_buckets``: each step draws whole demonstrations from one group of similar length, padded to
    that group's longest. Cut there, a batch has the loss and gradient it has padded to the longest of all;
    every group's steps are spread over the epoch; and the net fits as it does with one group."""
    tcfg = train_config(synthetic, tmp_path, epochs=60, eval_every=60, val_fraction=0.0, batch=2, length_buckets=3)
    _, _, pcfg, seq, _, norm, _ = train.prepare(tcfg, STREAM)
    plan = train.epoch_plan(tcfg, pcfg, seq)
    L = np.asarray(seq.length)
    assert [len(g) for g in plan.groups] and min(len(g) for g in plan.groups) >= 2
    assert plan.lengths == tuple(int(L[g].max()) for g in plan.groups) and plan.lengths[-1] == L.max()
    assert plan.steps_per_group == tuple(int(np.ceil(len(g) / 2)) for g in plan.groups)  # one pass, 2 a step
    assert plan.count == 2 * L.mean()
    for g in range(3):  # spread: no group's steps all at one end of the epoch
        where = np.flatnonzero(plan.step_group == g)
        assert len(where) == plan.steps_per_group[g] and where[0] < plan.steps / 2 < where[-1] + 1
    params = policy.init(pcfg, jax.random.key(0), int(seq.obs.shape[-1]), norm)
    idx = train.examples(pcfg, seq)[plan.groups[0][:2]]
    for count in (None, plan.count):
        cut, whole = (jax.value_and_grad(lambda p: train.example_loss(
            pcfg, p, seq, idx, jax.random.split(jax.random.key(1), 2), False, length=n, count=count))(params)
            for n in (plan.lengths[0], None))
        assert plan.lengths[0] < seq.obs.shape[1]
        np.testing.assert_allclose(cut[0], whole[0], rtol=1e-6)
        for a, b in zip(jax.tree.leaves(cut[1]), jax.tree.leaves(whole[1])):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-7)
    # Which group a step draws from is not random, so a vmapped scan keeps one branch a step.
    epoch = lambda p, o, k: train.epoch_step(pcfg, tcfg, seq, plan, p, o, k, train.hyper(tcfg, pcfg))
    stacked = jax.tree.map(lambda x: jnp.stack([x, x]), (params, optim.init(params)))
    jaxpr = jax.make_jaxpr(jax.vmap(epoch))(*stacked, jax.random.split(jax.random.key(2), 2)).jaxpr
    assert _branch_counts(jaxpr).count(3) == 1

    s = train.train(tcfg, STREAM)
    losses = [r["loss"] for r in s["history"]]
    assert s["steps_per_epoch"] == plan.steps
    assert losses[-1] < 0.1 * losses[0] and losses[-1] < 0.08, losses[-1]
    assert checkpoint.load(s["checkpoint"])["config"]["train"]["data"]["length_buckets"] == 3
    with pytest.raises(ValueError, match=r"length_buckets = 3 groups demonstrations by length for the stream"):
        train.epoch_plan(tcfg, dataclasses.replace(pcfg, attention="window"), seq)
    with pytest.raises(ValueError, match=r"length_buckets = 7 needs at least length_buckets × batch = 14"):
        train.epoch_plan(config.replace(tcfg, length_buckets=7), pcfg, seq)
    with pytest.raises(ValueError, match=r"TrainConfig.data.length_buckets = 0; must be >= 1"):
        config.replace(tcfg, length_buckets=0)


def test_resume_continues_to_the_same_result(synthetic, tmp_path):
    full = train.train(train_config(synthetic, tmp_path / "a"), SMALL)
    # Interrupted by the wall-clock budget after one epoch, off the evaluation schedule: it still checkpoints.
    half = train.train(train_config(synthetic, tmp_path / "b", max_seconds=1e-9), SMALL)
    assert half["epochs"] == 1 and half["stopped_on_time"] and not half["stopped_early"]
    resumed = train.train(train_config(synthetic, tmp_path / "b"), SMALL)
    assert resumed["epochs"] == 4
    for a, b in zip(jax.tree.leaves(full["params"]), jax.tree.leaves(resumed["params"])):
        np.testing.assert_array_equal(a, b)
    assert [r["loss"] for r in full["history"]] == [r["loss"] for r in resumed["history"]]


def test_resume_refuses_another_config(synthetic, tmp_path):
    train.train(train_config(synthetic, tmp_path, epochs=2), SMALL)
    with pytest.raises(ValueError, match="config mismatch"):
        train.train(train_config(synthetic, tmp_path, epochs=2, lr_max=1e-2), SMALL)
    # The device count is not part of the match: results do not depend on it (test_sharding.py).
    assert train.train(train_config(synthetic, tmp_path, epochs=2, devices=1), SMALL)["epochs"] == 2
    # The checkpoint holds every field (since schema 3): a stream run is not taken for a window one.
    assert checkpoint.load(tmp_path / "run" / "last.ckpt")["config"]["policy"]["attention"] == "window"
    with pytest.raises(ValueError, match="policy.attention: expected 'stream', checkpoint has 'window'"):
        train.train(train_config(synthetic, tmp_path, epochs=2), dataclasses.replace(SMALL, attention="stream"))


def test_solver_overrides_come_from_the_dataset_and_stay_with_the_checkpoint(synthetic, tmp_path):
    """A dataset collected with ``physics`` trains (and its checkpoint evaluates) on the same solver settings,
    unless TrainConfig.evaluation.physics says otherwise; a bad value names the field."""
    arrays, manifest = data.load(synthetic)
    fast = data.save(tmp_path / "fast", arrays, {"task": "lift", "physics": {"iterations": 4, "ls_iterations": 4}})
    s = train.train(train_config(synthetic, tmp_path / "a", dataset=str(fast), epochs=1, eval_every=1), SMALL)
    tcfg, _, _ = config.load_policy(s["checkpoint"])
    assert tcfg.evaluation.physics == "iterations=4,ls_iterations=4"
    m = train.task_for(tcfg).mj_model
    assert (m.opt.iterations, m.opt.ls_iterations) == (4, 4)
    s = train.train(train_config(synthetic, tmp_path / "b", dataset=str(fast), epochs=1, eval_every=1,
                         physics="iterations=5"), SMALL)
    assert config.load_policy(s["checkpoint"])[0].evaluation.physics == "iterations=5"
    # a dataset without the field (all before it existed) keeps the scene's, and the config records none
    s = train.train(train_config(synthetic, tmp_path / "c", epochs=1, eval_every=1), SMALL)
    assert config.load_policy(s["checkpoint"])[0].evaluation.physics == ""
    assert checkpoint.load(s["checkpoint"])["config"]["train"]["evaluation"]["physics"] == ""
    with pytest.raises(ValueError, match=r"TrainConfig.evaluation.physics = 'iterations=0'"):
        config.TrainEvalConfig(physics="iterations=0")


def test_wave_labels_must_come_from_the_same_slave_controller(synthetic, tmp_path):
    # The synthetic dataset's manifest names no controller: it counts as the impedance slave's.
    with pytest.raises(ValueError, match="collected with the slave controller 'wave_impedance'.*wave_osc"):
        train.train(train_config(synthetic, tmp_path, arch="WA_OSC", epochs=1), SMALL)


def test_policy_observes_its_own_previous_action():
    # MA ramps between commands: the tick-mean of the executed reference is half a step stale, while the
    # demonstrations' prev_xd_r is the previous label exactly. The policy must see its last output.
    from wavejax import policy, rollout, tasks

    task = tasks.make("lift", arch="MA", horizon=3)
    p = task.default_params()
    keys = policy.obs_keys_for(task, "MA")
    pcfg = dataclasses.replace(SMALL, arch="MA", obs_keys=keys, action_dim=7)
    obs = jax.eval_shape(task.reset, p, jax.random.key(0)).obs
    pparams = policy.init(pcfg, jax.random.key(1), sum(obs[k].shape[-1] for k in keys))
    actor = rollout.policy_actor(task, p, pcfg)

    # One compiled policy step called twice, not two inlined in one program: half the compile.
    step, key = jax.jit(actor.step), jax.random.key(2)
    ts1, a, _, _ = step(pparams, jax.jit(actor.init)(key, pparams), jax.jit(task.reset)(p, key), key)
    ts2, a, _, ticks2 = step(pparams, a, ts1, key)
    np.testing.assert_allclose(ts2.obs["prev_xd_r"], ts2.command, rtol=1e-6)  # the new command, reached at the end
    np.testing.assert_allclose(ticks2["command"][0], ts1.command + (ts2.command - ts1.command) / 25, rtol=1e-5)
    assert np.abs(ts2.command - ts1.command).max() > 1e-4                   # the ramp is not trivial


@pytest.mark.after_notebooks  # the small quickstart trains with the same rollouts
def test_end_to_end_smoke_on_teleoperated_lift(collected, tmp_path):
    _, (keys, ts, recs) = collected
    arrays = collect.demo_arrays(recs, np.flatnonzero(np.asarray(ts.success))[:6])
    ds = data.save(tmp_path / "ds", arrays, {"task": "lift"})
    tcfg = config.replace(TrainConfig(), dataset=str(ds), out=str(tmp_path / "run"), epochs=2, batch=16, passes=0.2,
                          eval_every=2, eval_envs=2)
    s = train.train(tcfg, SMALL)
    assert "rollout_success" in s["history"][-1] and np.isfinite(s["history"][-1]["loss"])
    assert 0.0 <= s["history"][-1]["rollout_reward"] <= 1.0
    assert s["best_checkpoint"].endswith("best.ckpt")
    _, pcfg, params = config.load_policy(s["checkpoint"])
    # The protocol on 2 environments over the task's horizon: the program of training's rollouts, which the
    # persistent compilation cache hands back. (The small quickstart notebook builds the same program, but its
    # kernel's key differs: JAX numbers private functions by what the process traced before, docs/testing.md.)
    cfg = evaluate.EvalConfig(seeds=1, envs=2, chunk=2)
    fn = evaluate.make_eval_fn(s["task"], s["task"].default_params(), pcfg, cfg.chunk, cfg.horizon)
    a = evaluate.evaluate(s["task"], pcfg, params, cfg, eval_fn=fn)
    b = evaluate.evaluate(s["task"], pcfg, params, cfg, eval_fn=fn)
    assert a["rollouts"] == 2 and a["successes"] + a["failures"] + a["nan_episodes"] == 2
    assert a["per_env_success"] == b["per_env_success"] and a["mean"] == b["mean"]
    assert fn._cache_size() == 1  # no recompilation on repeated calls


def test_a_dataset_without_an_observation_the_policy_needs_is_refused_by_name(synthetic, tmp_path):
    """An older dataset lacking an observation the task now has fails before training, naming it."""
    arrays, _ = data.load(synthetic)
    del arrays["obs/cube_yaw_error"]
    old = data.save(tmp_path / "old", arrays, {"task": "lift"})
    tcfg = config.replace(TrainConfig(), dataset=str(old), out=str(tmp_path / "run"), epochs=1, eval_envs=0)
    with pytest.raises(data.DatasetError, match="no observation 'cube_yaw_error'.*collect it again"):
        train.prepare(tcfg, SMALL)


def test_best_checkpoint_ranks_success_then_progress():
    rows = [{"rollout_success": 0.0, "rollout_reward": 0.3}, {"rollout_success": 0.0, "rollout_reward": 0.5},
            {"rollout_success": 0.0, "rollout_reward": float("nan")}, {"rollout_success": 0.0}]
    ranked = sorted(rows, key=train._rollout_score, reverse=True)
    assert ranked[0] is rows[1] and ranked[1] is rows[0]      # Wipe-like: no success, more blobs wiped wins
    assert train._rollout_score({"rollout_success": 0.1, "rollout_reward": 0.0}) > train._rollout_score(rows[1])
