"""The mujoco C backend (wavejax.native): agreement with MJX, every architecture, determinism, the jit cache,
NaN and instability reporting, and the clear refusals of what it does not run."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import architectures, evaluate, native, policy, rollout, tasks
from wavejax.tasks.base import TICKS
from conftest import VBATCH, vreset

#: a wave down and to the side with the gripper closing (the arm starts slowly: 5 mrad in 8 policy steps)
ACTION = jnp.array([0.8, 0.0, -0.8, 0.0, 0.0, 0.3, 1.0])


def held(task, horizon=None):
    """Rollouts whose actor holds the action it is given (its ``act_input``)."""
    keys = policy.obs_keys_for(task, task.arch.name)
    driver = native.policy_driver(task, policy.window_memory(2, lambda action, w, m: action), keys)
    return native.Rollouts(task, task.default_params(), driver, horizon=horizon)


@pytest.fixture(scope="module")
def lift_held(lift_wa):
    """Lift WA's held-action rollouts, compiled once for the module (the horizon is a run argument)."""
    return held(lift_wa)


def small_policy(task, context=4, **kw):
    keys = policy.obs_keys_for(task, task.arch.name)
    cfg = policy.PolicyConfig(**{"arch": task.arch.name, "obs_keys": keys, "dropout": 0.0, "action_dim": 7,
                                 "layers": 1, "heads": 2, "embed": 16, "hidden": 16, "context": context, **kw})
    obs = jax.eval_shape(task.reset, task.default_params(), jax.random.key(0)).obs
    return cfg, policy.init(cfg, jax.random.key(1), sum(obs[k].shape[-1] for k in keys))


def test_c_physics_follows_mjx_over_eight_policy_steps(lift_wa, lift_vreset, lift_vstep, lift_held):
    """The same reset states and held action through MJX (float32) and mujoco C (float64), eight policy
    steps of 25 ticks: the arm, fingers and cube end within 1e-4 of each other, against 3 mrad or more of
    travel."""
    p = lift_wa.default_params()
    keys = jax.random.split(jax.random.key(3), VBATCH)
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (VBATCH,) + x.shape), p)
    s0 = lift_vreset(params, jax.vmap(lambda k: rollout.episode_keys(k)[0])(keys))  # as run() resets
    s = s0
    for _ in range(8):
        s = lift_vstep(params, s, jnp.broadcast_to(ACTION, (VBATCH, 7)))
    r = lift_held.run(keys, ACTION, horizon=8)
    assert not r["nan"].any() and (r["steps"] == 8).all() and not r["warnings"].any()
    qpos = np.asarray(s.data.qpos)
    travel = np.abs(qpos - np.asarray(s0.data.qpos))[:, lift_wa.robot.arm_qpos].max(1)
    assert travel.min() > 3e-3
    np.testing.assert_allclose(r["qpos"][:, :12], qpos[:, :12], atol=1e-4)  # arm, fingers, cube position


# Door's fields (the frame's pose) are opt-in: about 40 s of compiling its reset on this CPU.
@pytest.mark.parametrize("name", ["lift", pytest.param("door", marks=pytest.mark.slow)])
def test_episode_model_fields_reach_every_c_simulation(name, lift_vreset):
    """Each simulation starts where MJX's reset put it, with its episode's model (Lift's cube size and
    mass, Door's frame pose): every body and site position agrees."""
    task = tasks.make(name)
    ts = vreset(lift_vreset, task, jax.random.split(jax.random.key(0), 4))
    fields = native.episode_fields_fn(task)(ts.episode)
    assert set(fields) == ({"geom_size", "body_mass", "body_inertia"} if name == "lift" else {"body_pos", "body_quat"})
    read = {k: jax.ShapeDtypeStruct(getattr(ts.data, k).shape[1:], jnp.float32) for k in ("xpos", "site_xpos")}
    sim = native.Physics(task, np.asarray(ts.data.qpos), np.asarray(ts.data.ctrl), fields, read)
    f = sim.fields()
    np.testing.assert_allclose(f["xpos"], ts.data.xpos, atol=1e-5)
    np.testing.assert_allclose(f["site_xpos"], ts.data.site_xpos, atol=1e-5)
    if name == "lift":  # the cube's mass reaches the physics: a heavier cube has a larger inertia entry
        mass = fields["body_mass"][:, task.mj_model.body("cube").id]
        assert np.ptp(mass) > 0


# WA: the tests around. MA, whose command is a velocity, runs by default; the other wave architectures share
# WA's physics path and differ in the JAX controller, which test_controllers covers (opt-in: 13-14 s each).
@pytest.mark.parametrize("arch", [a if a == "MA" else pytest.param(a, marks=pytest.mark.slow)
                                  for a in sorted(set(architectures.ARCHITECTURES) - {"WA"})])
def test_every_architecture_runs_on_c_physics(arch):
    task = tasks.make("lift", arch=arch)
    # a tenth of the wave: MA reads the command as a velocity [m/s, rad/s]
    r = held(task, horizon=1).run(jax.random.split(jax.random.key(0), 2), ACTION.at[:6].multiply(0.1))
    assert (r["steps"] == 1).all() and not r["nan"].any()
    assert np.isfinite(r["qpos"]).all()


def test_c_evaluation_is_deterministic_and_compiles_once(lift_wa):
    task = lift_wa
    cfg, params = small_policy(task)
    ecfg = evaluate.EvalConfig(seeds=2, envs=3, horizon=3, backend="c")
    fn = evaluate.make_eval_fn(task, task.default_params(), cfg, ecfg.chunk, ecfg.horizon, backend="c")
    a = evaluate.evaluate(task, cfg, params, ecfg, eval_fn=fn)
    b = evaluate.evaluate(task, cfg, params, ecfg, eval_fn=fn)
    assert fn._cache_size() == 1
    assert a["per_env_success"] == b["per_env_success"] and a["mean_reward"] == b["mean_reward"]
    assert a["rollouts"] == 6 and a["mean_steps"] == 3 and a["nan_episodes"] == 0 and a["backend"] == "c"


def test_a_stream_policy_acts_in_closed_loop_as_its_sequence_forward_over_what_it_saw(lift_wa):
    """The stream attention in a rollout: from the records of 7 policy steps in mujoco C (context 3, so the
    cache's ring wraps), the sequence forward over each episode's observations, with the policy's own
    previous action, gives the actions that were taken."""
    task, horizon = lift_wa, 7
    cfg, params = small_policy(task, context=3, layers=2, attention="stream")
    params["transformer"]["rel_bias"] = jax.random.normal(jax.random.key(2), params["transformer"]["rel_bias"].shape)
    driver = native.policy_driver(task, policy.memory(cfg), cfg.obs_keys)
    r = native.Rollouts(task, task.default_params(), driver, horizon=horizon, record=True).run(
        jax.random.split(jax.random.key(3), 2), params)
    rec = r["records"]
    assert rec["valid"].all() and not r["nan"].any()
    motion = rec["u_ticks"][:, :, -1]                       # (n, T, 6): held, each step's new command
    prev = np.concatenate([np.zeros_like(motion[:, :1]), motion[:, :-1]], 1)
    obs = policy.flatten_obs({**rec["obs"], task.arch.action_obs[0]: prev}, cfg.obs_keys)
    seq = jax.vmap(lambda o: policy.denormalize(params, policy.apply(cfg, params, o, jnp.ones(horizon, bool)), o))(obs)
    np.testing.assert_allclose(seq[..., :6], motion, atol=1e-5)
    np.testing.assert_allclose(seq[..., 6], rec["gripper"], atol=1e-5)
    assert np.abs(np.diff(motion, axis=1)).max() > 1e-3    # the policy's actions change as it sees more


def test_a_nan_action_ends_every_episode_as_nan_not_as_failure(lift_held):
    r = lift_held.run(jax.random.split(jax.random.key(0), VBATCH), jnp.full(7, jnp.nan), horizon=4)
    assert r["nan"].all() and not r["success"].any() and (r["steps"] == 1).all()


def test_episodes_ended_by_the_task_stop_stepping_in_c(lift_wa, lift_held):
    """An episode that the task's own verdict ends, a success or a failure rather than a NaN, is no longer
    stepped in mujoco C: its simulation's clock stops at the step that ended it while the others run to
    the horizon. The evaluate hook here calls an episode a success where its cube lies at +y, and a
    failure where it lies beyond the median x, from the first step on."""
    task = lift_wa
    keys = jax.random.split(jax.random.key(7), VBATCH)
    cube = np.asarray(lift_held._reset(lift_held.params, keys).episode.cube_pos)  # the program run() resets with
    x_cut = float(np.median(cube[:, 0]))

    def evaluate(m, d, ep, s):
        success = ep.cube_pos[1] > 0.0
        return success, success.astype(jnp.float32), ep.cube_pos[0] > x_cut

    runner = held(task._replace(spec=task.spec._replace(evaluate=evaluate)))
    horizon = 4
    r = runner.run(keys, ACTION, horizon=horizon)
    success, failure = cube[:, 1] > 0.0, (cube[:, 1] <= 0.0) & (cube[:, 0] > x_cut)
    assert success.any() and failure.any() and not (success | failure).all()  # the keys split the batch
    np.testing.assert_array_equal(r["success"], success)
    assert not r["nan"].any() and (r["steps"] == np.where(success | failure, 1, horizon)).all()
    clock = np.concatenate([s.batch.bind("time") for s in runner._sims])  # each simulation's own time
    np.testing.assert_allclose(clock, r["steps"] * TICKS * task.mj_model.opt.timestep, rtol=1e-9)


def test_unstable_simulations_are_flagged_and_no_longer_stepped(lift_wa, lift_vreset):
    """A blow-up (MuJoCo C warns and resets the data) and a non-finite torque each end their simulation
    alone; the others step on."""
    task = lift_wa
    ts = vreset(lift_vreset, task, jax.random.split(jax.random.key(0), 3))
    sim = native.Physics(task, np.asarray(ts.data.qpos), np.asarray(ts.data.ctrl),
                         native.episode_fields_fn(task)(ts.episode))
    sim.batch.qvel[1, 0] = 1e12
    tau = np.zeros((3, 7), np.float32)
    tau[2, 3] = np.nan
    active = np.ones(3, bool)
    _, bad = sim.tick(tau, np.zeros(3), active)
    assert bad.tolist() == [False, True, True]
    time = sim.batch.bind("time").copy()
    _, bad = sim.tick(np.zeros((3, 7)), np.zeros(3), active)
    moved = sim.batch.bind("time") - time
    assert bad.tolist() == [False, True, True] and moved[0] > 0 and (moved[1:] == 0).all()


def test_the_data_read_is_found_by_tracing_the_hooks(lift_wa):
    """Lift reads the cube's pose (xpos, xquat) and no contact sensor unless the policy observes "force";
    Wipe's task state reads the geoms (the arm-on-table test) and the sensor (its tool force)."""
    base = {"qpos", "qvel", "site_xpos", "site_xmat", "cdof", "subtree_com", "qfrc_bias"}
    assert set(native.data_fields(lift_wa, with_force=False)) == base | {"xpos", "xquat"}
    assert set(native.data_fields(lift_wa, with_force=True)) == base | {"xpos", "xquat", native.CONTACT}
    wipe = tasks.make("wipe")
    shapes = native.data_fields(wipe, with_force=False)
    assert set(shapes) == base | {"geom_xpos", "geom_xmat", native.CONTACT}
    assert shapes["site_xmat"].shape == (1, 3, 3) and shapes[native.CONTACT].shape == (9,)  # MJX's layout


def test_a_ticks_packing_round_trips_every_field_and_flag():
    """The tick's callback carries one array each way (native.TickPacking); what goes through it comes back
    bit for bit, NaN torques included, and a field that is not float32 is refused by name."""
    n, rng = 5, np.random.default_rng(0)
    shapes = {"qpos": (16,), "site_xmat": (1, 3, 3), "mass": (7, 7)}
    fields = {k: rng.normal(size=(n, *sh)).astype(np.float32) for k, sh in shapes.items()}
    packing = native.TickPacking(fields)
    bad = np.array([False, True, False, False, True])
    f, flags = packing.unpack(jnp.asarray(packing.pack_out(fields, bad)))
    for k, v in fields.items():
        np.testing.assert_array_equal(np.asarray(f[k]), v)
    np.testing.assert_array_equal(np.asarray(flags), bad)
    tau = rng.normal(size=(n, 7)).astype(np.float32)
    tau[2, 3] = np.nan
    fingers, active = rng.normal(size=n).astype(np.float32), ~bad
    x = np.asarray(packing.pack_in(jnp.int32(1), tau, fingers, active))
    assert packing.shard(x) == 1
    for got, want in zip(packing.unpack_in(x), (tau, fingers, active)):
        np.testing.assert_array_equal(got, want)
    with pytest.raises(TypeError, match=r"float32 to be packed; got \['qpos \(float64\)'\]"):
        native.TickPacking({**fields, "qpos": fields["qpos"].astype(np.float64)})


def test_the_c_model_is_the_tasks_with_a_sensor():
    """Solver overrides made on the task's model reach the C model, and it steps exactly as the task's own
    model does: only the sensor is added."""
    import mujoco

    task = tasks.make("lift", physics={"iterations": 3, "guard_condim": 1})
    m, src = native.c_model(task), task.mj_model
    assert m.nsensor == src.nsensor + 1 and m.opt.iterations == 3
    np.testing.assert_array_equal(m.pair_dim, src.pair_dim)
    d, d_src = mujoco.MjData(m), mujoco.MjData(src)
    rng = np.random.default_rng(0)
    for _ in range(300):
        d.ctrl[:] = d_src.ctrl[:] = rng.normal(0.0, 5.0, m.nu)
        mujoco.mj_step(m, d)
        mujoco.mj_step(src, d_src)
    np.testing.assert_array_equal(d.qpos, d_src.qpos)
    assert np.abs(d.qpos - src.qpos0).max() > 0.1  # it moved


def test_what_the_c_backend_does_not_run_is_refused_clearly(lift_wa):
    # a hook that reads MJX's contact list, which mujoco C's batch does not return per simulation
    spec = lift_wa.spec._replace(evaluate=lambda m, d, ep, s: (d._impl.contact.dist[0] < 0, 0.0, False))
    with pytest.raises(NotImplementedError, match=r"reads data \['_impl'\]"):
        held(lift_wa._replace(spec=spec))
    with pytest.raises(ValueError, match="EvalConfig.backend = 'gpu'"):
        evaluate.EvalConfig(backend="gpu")
