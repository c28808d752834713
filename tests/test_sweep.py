"""Evaluation sweeps: the latency/interpolation command source, grid construction, and one jitted sweep
over checkpoints x gains x latency that agrees with rollouts run point by point."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import cli, controllers, evaluate, policy, rollout, sweep
from wavejax.policy import PolicyConfig
from wavejax.tasks.base import TICKS, TaskParams, hold_or_ramp

TINY = PolicyConfig(layers=1, heads=2, embed=16, hidden=32, context=4, dropout=0.0)
HORIZON = 3


def _ticks(source, prev, new):
    k = jnp.arange(TICKS, dtype=jnp.float32)
    return jax.vmap(lambda k: source((prev, new), None, k)[0])(k)


@pytest.mark.parametrize("interpolate", [False, True])
def test_traced_source_matches_the_static_one_at_zero_latency(interpolate):
    prev, new = jnp.arange(6.0), jnp.arange(6.0) * -2.0 + 1.0
    static = _ticks(hold_or_ramp(interpolate), prev, new)
    traced = jax.jit(lambda i, lat: _ticks(hold_or_ramp(i, lat), prev, new))(jnp.bool_(interpolate), 0.0)
    np.testing.assert_allclose(static, traced, rtol=1e-6, atol=1e-6)


def test_latency_keeps_the_old_command_then_holds_or_ramps():
    prev, new, L = jnp.zeros(6), jnp.ones(6), 5
    held = _ticks(hold_or_ramp(False, L), prev, new)
    ramp = _ticks(hold_or_ramp(True, L), prev, new)
    np.testing.assert_array_equal(held[:L], 0.0)
    np.testing.assert_array_equal(held[L:], 1.0)
    np.testing.assert_array_equal(ramp[:L], 0.0)
    np.testing.assert_allclose(ramp[L:, 0], np.arange(1, TICKS - L + 1) / (TICKS - L), rtol=1e-6)
    with pytest.raises(ValueError, match="latency = 25"):
        hold_or_ramp(False, TICKS)


def test_grid_is_the_product_and_gains_follow_the_config(lift_wa):
    cfg = sweep.SweepConfig(axes=(("gains.b", (25.0, 75.0)), ("ranges.cube_half", (0.02, (0.021, 0.022))),
                                  ("latency", (0, 3))), seeds=1, envs=1, chunk=1)
    grid = sweep.make_grid(lift_wa, cfg)
    assert len(cfg.points) == 8 and grid.latency.shape == (8,)
    np.testing.assert_array_equal(grid.gains.b[0], [25.0] * 6)
    np.testing.assert_array_equal(grid.gains.d[0], [25.0] * 6)  # d = d_over_b * b follows b
    np.testing.assert_array_equal(grid.gains.k[0], [150.0] * 6)
    np.testing.assert_allclose(grid.ranges.cube_half[0], [0.02, 0.02])
    np.testing.assert_allclose(grid.ranges.cube_half[2], [0.021, 0.022])
    np.testing.assert_array_equal(grid.latency[:2], [0, 3])
    assert not bool(grid.interpolate.any())  # WA holds
    with pytest.raises(ValueError, match="sweep axis 'gains.q' is unknown"):
        sweep.make_grid(lift_wa, sweep.SweepConfig(axes=(("gains.q", (1.0,)),)))
    with pytest.raises(ValueError, match="b_v = 0.0; must be > 0"):
        sweep.make_grid(lift_wa, sweep.SweepConfig(axes=(("gains.b", (0.0,)),)))
    with pytest.raises(ValueError, match="allowed integers 0..24"):
        sweep.make_grid(lift_wa, sweep.SweepConfig(axes=(("latency", (25,)),)))


@pytest.fixture(scope="module")
def two_policies(lift_wa):
    keys = policy.obs_keys_for(lift_wa, "WA")
    pcfg = dataclasses.replace(TINY, obs_keys=keys)
    obs_dim = sum(int(np.prod(np.shape(v))) for k, v in jax.eval_shape(
        lift_wa.reset, lift_wa.default_params(), jax.random.key(0)).obs.items() if k in keys)
    # Scaled outputs so the two random policies drive the arm measurably differently.
    norm = policy.identity_norm(obs_dim, 7) | {"act_std": jnp.full(7, 3.0)}
    return pcfg, [policy.init(pcfg, jax.random.key(s), obs_dim, norm) for s in (1, 2)]


AXES = (("gains.b", (75.0, 150.0)), ("latency", (0, 7)), ("interpolate", (False, True)))
QPOS = lambda ts: ts.data.qpos  # noqa: E731


def _sweep(task, two_policies):
    """16 points (checkpoint x b x latency x interpolation) x 2 seeds x 1 environment, final qpos recorded."""
    pcfg, pols = two_policies
    cfg = sweep.SweepConfig(axes=AXES, seeds=2, envs=1, chunk=8, horizon=HORIZON)
    fn = sweep.make_sweep_fn(task, pcfg, cfg.chunk, HORIZON, stacked=True, record=QPOS)
    res = sweep.run(task, pcfg, pols, cfg, labels=["p1", "p2"], record=QPOS, sweep_fn=fn)
    points = [dict(checkpoint=c, **p) for c in (0, 1) for p in cfg.points]  # run() adds the checkpoint axis
    return cfg, res, points, fn


# mujoco C (the CPU's default) by default; MJX too in the slow tier
@pytest.fixture(scope="module", params=["c", pytest.param("mjx", marks=pytest.mark.slow)])
def swept(request, lift_wa, lift_c, two_policies):
    task = lift_c if request.param == "c" else lift_wa
    return (task, *_sweep(task, two_policies))


def test_sweep_tabulates_every_point_and_each_point_is_its_own(two_policies, swept, tmp_path):
    pcfg, pols = two_policies
    task, cfg, res, points, fn = swept
    G, N = len(points), cfg.seeds * cfg.envs
    got = res["recorded"]
    assert got.shape[:2] == (G, N) and res["points"] == G
    # Every axis changes the outcome...
    for a, b in ((0, 8), (0, 4), (0, 2), (0, 1)):
        assert not np.allclose(got[a], got[b], atol=1e-4), (points[a], points[b])
    # ...and a point's rollouts come out the same in a grid of copies of that point alone (same shapes,
    # so the same compiled program): the per-rollout gather picks each point's settings.
    for g in (5, 10, 15):
        p = points[g]
        same = tuple((name, (p[name],) * len(values)) for name, values in AXES)
        alone = sweep.run(task, pcfg, pols, dataclasses.replace(cfg, axes=(("checkpoint", (p["checkpoint"],) * 2),)
                                                                 + same), record=QPOS, sweep_fn=fn)["recorded"]
        np.testing.assert_allclose(alone, np.broadcast_to(got[g], alone.shape), atol=1e-6)

    rows = res["rows"]
    assert [(r["checkpoint"], r["gains.b"], r["latency"], r["interpolate"]) for r in rows] == [
        (["p1", "p2"][p["checkpoint"]], p["gains.b"], p["latency"], p["interpolate"]) for p in points]
    for r in rows:
        assert len(r["per_seed"]) == 2 and r["rollouts"] == N
        assert r["successes"] + r["failures"] + r["nan_episodes"] == N
        assert r["mean_steps"] == HORIZON  # a random policy lifts nothing in 3 steps
    paths = sweep.save(tmp_path, res)
    lines = paths["csv"].read_text().splitlines()
    assert lines[0].split(",")[:6] == ["task", "arch", "checkpoint", "gains.b", "latency", "interpolate"]
    assert len(lines) == G + 1 and lines[0].endswith("seed_0,seed_1")
    pytest.importorskip("matplotlib")
    two = [r for r in rows if r["checkpoint"] == "p1" and not r["interpolate"]]
    assert sweep.plot(two, res["axes"], tmp_path / "p.png").stat().st_size > 1000
    assert sweep.plot(rows, res["axes"], tmp_path / "q.png").stat().st_size > 1000


@pytest.mark.slow
def test_sweep_equals_rollouts_with_explicit_params(lift_wa, two_policies):
    """Each point against ``run_until_done`` with its TaskParams built by hand and its own policy unstacked
    (MJX: the same float32 computation in two layouts)."""
    pcfg, pols = two_policies
    cfg, res, points, _ = _sweep(lift_wa, two_policies)

    def direct(pp, b, lat, interp, key):
        six = jnp.full(6, b)
        params = TaskParams(gains=controllers.ControllerConfig().gains()._replace(b=six, d=six),
                            ranges=lift_wa.default_params().ranges)
        actor = rollout.policy_actor(lift_wa, params, pcfg, interpolate=interp, latency=lat)
        return rollout.run_until_done(lift_wa, params, actor, key, pp, HORIZON).data.qpos

    ref = jax.jit(jax.vmap(direct, in_axes=(None, None, None, None, 0)))
    keys = evaluate.env_keys(cfg.seeds, cfg.envs)
    want = np.stack([np.asarray(ref(pols[p["checkpoint"]], jnp.float32(p["gains.b"]), jnp.float32(p["latency"]),
                                    jnp.bool_(p["interpolate"]), keys)) for p in points])
    np.testing.assert_allclose(res["recorded"], want, atol=2e-5)


def test_cli_axis_parsing():
    assert sweep.parse_axis("gains.b=25,75") == ("gains.b", (25.0, 75.0))
    assert sweep.parse_axis("latency=0,5") == ("latency", (0, 5))
    assert sweep.parse_axis("interpolate=false,true") == ("interpolate", (False, True))
    assert sweep.parse_axis("ranges.cube_half=0.02:0.021,0.022") == ("ranges.cube_half", ((0.02, 0.021), 0.022))
    with pytest.raises(ValueError, match="expected NAME=V1,V2"):
        sweep.parse_axis("gains.b")
    with pytest.raises(ValueError, match="not a number"):
        sweep.parse_axis("gains.b=x")


def test_a_sweep_reports_its_phases(lift_c, two_policies):
    """A sweep says when its program has compiled, then how far the policy steps have got."""
    pcfg, pols = two_policies
    events = []
    cfg = sweep.SweepConfig(axes=(("latency", (0, 3)),), seeds=1, envs=2, horizon=2)
    res = sweep.run(lift_c, pcfg, pols[:1], cfg, progress=lambda *e: events.append(e))
    assert events[0][0] == "compiled" and {e[0] for e in events[1:]} == {"step"}
    assert max(e[1] for e in events[1:]) == 2 and len(res["rows"]) == 2


@pytest.mark.slow  # the quickstart's MA training (about 3 minutes), then a latency sweep on each backend (about 5)
def test_a_latency_sweep_gives_the_same_success_rates_on_both_backends(tmp_path):
    """Parity of a sweep: a trained policy's success at 0 / 10 / 20 ticks of latency in MJX and in mujoco C
    agree within two standard errors of the seeds' spread (the protocol's noise), and one episode's worth."""
    assert cli.main(["quickstart", "--out", str(tmp_path), "--seeds", "1", "--envs", "2"]) == 0
    seeds, envs = 4, 25
    rows = {backend: sweep.sweep_checkpoints([tmp_path / "MA" / "last.ckpt"], sweep.SweepConfig(
        axes=(("latency", (0, 10, 20)),), seeds=seeds, envs=envs), backend=backend)["rows"] for backend in ("mjx", "c")}
    assert min(r["mean"] for r in rows["c"]) >= 0.5, rows["c"]  # a policy that succeeds: the check means something
    for a, b in zip(rows["mjx"], rows["c"]):
        noise = 2 * max(a["sd"], b["sd"]) / np.sqrt(seeds) + 1 / (seeds * envs)
        assert abs(a["mean"] - b["mean"]) <= noise, (a, b)
