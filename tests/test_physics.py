"""The physics backends (wavejax.physics): MJX's adapter, mujoco C's batch, and the two agreeing.

Both backends run the same task core, actors and loops; what is checked here is what differs: where the
state lives (C's float64 simulations behind ids), what C can and cannot read, and how closely the two
engines agree from the same keys.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from wavejax import architectures, collect, physics, policy, rollout, tasks
from wavejax.physics import mjx as mjx_physics, mujoco_c
from wavejax.tasks import base
from wavejax.tasks.base import TICKS
from conftest import VBATCH, vreset

#: a wave down and to the side with the gripper closing (the arm starts slowly: 5 mrad in 8 policy steps)
ACTION = jnp.array([0.8, 0.0, -0.8, 0.0, 0.0, 0.3, 1.0])


def held_fn(task, chunk=None, n=VBATCH):
    """Jitted ``(keys, action, horizon) -> final states`` of an actor that holds ``action`` (its input), on
    the task's backend, as evaluation runs a policy; ``horizon`` is traced (one program for every one)."""
    p = task.default_params()
    keys_obs = policy.obs_keys_for(task, task.arch.name)
    actor = rollout.memory_actor(task, p, policy.window_memory(2, lambda action, w, m: action), keys_obs)
    chunk = rollout.default_chunk(task.backend, n, chunk)

    def run(keys, action, horizon):
        return rollout.batched(lambda k, sims: rollout.run_until_done_batch(
            task, lambda _: (p, actor, action), k, horizon=horizon, sims=sims), keys, chunk, per_chunk=True,
            backend=task.backend)

    return jax.jit(run)


def with_spec(task, spec):
    """``task`` rebuilt on its backend with other hooks."""
    sensored = tasks.mj_model(task.name, hand_wrench=True) if task.backend == "c" else None
    return base.build(spec, task.mj_model, task.arch.name, backend=task.backend, sensored=sensored)


@pytest.fixture(scope="module")
def lift_held_c(lift_c):
    return held_fn(lift_c)


def test_backends_are_named_and_resolved():
    assert physics.resolve("auto") == ("c" if jax.default_backend() == "cpu" else "mjx")
    assert physics.resolve("mjx") == "mjx"
    with pytest.raises(ValueError, match=r"backend = 'gpu' is unknown; allowed: \['auto', 'mjx', 'c'\]"):
        tasks.make("lift", backend="gpu")


def test_the_mjx_adapter_reads_contacts_and_constraint_rows(lift_wa, lift_vreset):
    """The one module that reads MJX's internals: its constraint rows, contacts and their forces, as MJX lays
    them out (an MJX upgrade that moves them fails here first)."""
    ts = vreset(lift_vreset, lift_wa, jax.random.split(jax.random.key(0), 2))
    d = jax.tree.map(lambda x: x[0], ts.data)
    m = lift_wa.model
    assert mjx_physics.constraint_rows(d) == d._impl.efc_J.shape[0] > 0
    # one jitted program (op by op, the contact forces take half a minute of dispatch)
    c, wrench = jax.jit(lambda d: (mjx_physics.contacts(m, d), mjx_physics.contact_wrench(m, lift_wa.robot, d)))(d)
    n = c.geom.shape[0]
    assert n > 0 and c.frame.shape == (n, 3, 3) and c.force.shape == (n, 6) and c.dist.shape == (n,)
    assert mjx_physics.contact_friction(d).shape[-1] == 5
    # data_shapes, which the C backend reads MJX's layout from, is the shape of the data start returns
    want = jax.eval_shape(lift_wa.physics.start, m, jnp.zeros(m.nq), jnp.zeros(m.nu))
    assert jax.tree.structure(mjx_physics.data_shapes(m)) == jax.tree.structure(want)
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: (a.shape, a.dtype) == (b.shape, b.dtype),
                                            mjx_physics.data_shapes(m), want)))
    # at the reset pose the hand touches nothing: no wrench
    np.testing.assert_array_equal(np.asarray(wrench), 0.0)


def test_backends_start_from_the_same_states(lift_wa, lift_c, lift_vreset, lift_c_vreset):
    """From the same keys both backends sample the same episodes and start states bitwise; the kinematics
    MuJoCo C computes (float64, then float32) agree with MJX's to float32 rounding."""
    keys = jax.random.split(jax.random.key(3), VBATCH)
    p = lift_wa.default_params()
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (VBATCH,) + x.shape), p)
    m = lift_vreset(params, keys)
    c = lift_c_vreset(params, keys, jnp.arange(VBATCH))
    for a, b in zip(jax.tree.leaves(m.episode), jax.tree.leaves(c.episode)):
        np.testing.assert_array_equal(a, b)
    for k in ("qpos", "qvel"):
        np.testing.assert_array_equal(getattr(m.data, k), getattr(c.data, k), err_msg=k)
    for k in ("site_xpos", "xpos", "site_xmat"):
        np.testing.assert_allclose(getattr(m.data, k), getattr(c.data, k), atol=2e-6, err_msg=k)
    for k in m.obs:
        np.testing.assert_allclose(m.obs[k], c.obs[k], atol=2e-6, err_msg=k)


def test_c_physics_follows_mjx_over_eight_policy_steps(lift_wa, lift_c, lift_vreset, lift_vstep, lift_c_vreset,
                                                       lift_c_vstep):
    """The same reset states and held action through MJX (float32) and mujoco C (float64), eight policy
    steps of 25 ticks, by the very same step function: the arm, fingers and cube end within 1e-4 of each
    other, against 3 mrad or more of travel."""
    p = lift_wa.default_params()
    keys = jax.random.split(jax.random.key(3), VBATCH)
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (VBATCH,) + x.shape), p)
    actions = jnp.broadcast_to(ACTION, (VBATCH, 7))
    s0 = lift_vreset(params, keys)
    s, c = s0, lift_c_vreset(params, keys, jnp.arange(VBATCH))
    for _ in range(8):
        s, c = lift_vstep(params, s, actions), lift_c_vstep(params, c, actions)
    assert not np.asarray(c.nan).any() and (np.asarray(c.t) == 8).all()
    qpos = np.asarray(s.data.qpos)
    travel = np.abs(qpos - np.asarray(s0.data.qpos))[:, lift_wa.robot.arm_qpos].max(1)
    assert travel.min() > 3e-3
    np.testing.assert_allclose(np.asarray(c.data.qpos)[:, :12], qpos[:, :12], atol=1e-4)  # arm, fingers, cube
    warnings = lift_c.physics.sims.warnings(np.arange(VBATCH))
    assert warnings.shape == (VBATCH, mujoco.mjtWarning.mjNWARNING.value) and not warnings.any()


def test_the_data_c_reads_is_found_by_tracing_the_hooks(lift_c):
    """Lift reads the cube's pose (xpos, xquat); Wipe's task state reads the geoms (the arm-on-table test);
    both the hand's contact sensor (the "force" observation) and the arm's mass matrix."""
    base_fields = {"qpos", "qvel", "site_xpos", "site_xmat", "cdof", "subtree_com", "qfrc_bias",
                   mujoco_c.CONTACT, mujoco_c.MASS}
    assert set(lift_c.physics.read) == base_fields | {"xpos", "xquat"}
    wipe = tasks.make("wipe", backend="c")
    assert set(wipe.physics.read) == base_fields | {"geom_xpos", "geom_xmat"}
    assert wipe.physics.read["site_xmat"].shape == (1, 3, 3)  # MJX's layout


def test_each_c_simulation_gets_its_episodes_model(lift_c):
    """What Lift's episode_model sets (the cube's size, mass and inertia) is found by tracing and reaches
    each simulation: a heavier cube has a larger inertia entry in C's mass matrix, per simulation."""
    found = {name for _, name in mujoco_c.episode_fields(lift_c.spec.episode_model, lift_c.model,
                                                         jax.eval_shape(lift_c.spec.sample_episode,
                                                                        lift_c.default_params().ranges,
                                                                        jax.random.key(0)))}
    assert found == {"geom_size", "body_mass", "body_inertia"}
    keys = jax.random.split(jax.random.key(1), 4)
    ts = jax.jit(jax.vmap(lift_c.reset, in_axes=(None, 0, 0)))(lift_c.default_params(), keys, jnp.arange(4))
    group = lift_c.physics.sims.groups[0]
    cube = lift_c.mj_model.body("cube").id
    want = jax.vmap(lambda ep: lift_c.spec.episode_model(lift_c.model, ep).body_mass[cube])(ts.episode)
    mass = group.batch.expand("body_mass")[:, cube]
    np.testing.assert_allclose(mass, np.asarray(want), rtol=1e-6)
    assert np.ptp(mass) > 0


# MA runs by default, its command a velocity; the other wave architectures share WA's physics path and differ
# in the JAX controller, which test_controllers covers (opt-in).
@pytest.mark.parametrize("arch", [a if a == "MA" else pytest.param(a, marks=pytest.mark.slow)
                                  for a in sorted(set(architectures.ARCHITECTURES) - {"WA"})])
def test_every_architecture_runs_on_c_physics(arch):
    task = tasks.make("lift", arch=arch, backend="c")
    # a tenth of the wave: MA reads the command as a velocity [m/s, rad/s]
    ts = held_fn(task, n=2)(jax.random.split(jax.random.key(0), 2), ACTION.at[:6].multiply(0.1), 1)
    assert (np.asarray(ts.t) == 1).all() and not np.asarray(ts.nan).any()
    assert np.isfinite(np.asarray(ts.data.qpos)).all()


def test_a_nan_action_ends_every_episode_as_nan_not_as_failure(lift_held_c):
    ts = lift_held_c(jax.random.split(jax.random.key(0), VBATCH), jnp.full(7, jnp.nan), 4)
    assert np.asarray(ts.nan).all() and not np.asarray(ts.success).any() and (np.asarray(ts.t) == 1).all()


def test_episodes_ended_by_the_task_stop_stepping_in_c(lift_c):
    """An episode that the task's own verdict ends, a success or a failure rather than a NaN, is no longer
    stepped in mujoco C: its simulation's clock stops at the step that ended it while the others run to
    the horizon. The evaluate hook here calls an episode a success where its cube lies at +y, and a
    failure where it lies beyond the median x, from the first step on."""
    task = lift_c
    keys = jax.random.split(jax.random.key(7), VBATCH)
    k_reset = jax.vmap(lambda k: rollout.episode_keys(k)[0])(keys)
    cube = np.asarray(jax.vmap(lambda k: task.spec.sample_episode(task.default_params().ranges,
                                                                  jax.random.split(k)[0]))(k_reset).cube_pos)
    x_cut = float(np.median(cube[:, 0]))

    def verdict(m, d, ep, s):
        success = ep.cube_pos[1] > 0.0
        return success, success.astype(jnp.float32), ep.cube_pos[0] > x_cut

    judged = with_spec(task, task.spec._replace(evaluate=verdict))
    horizon = 4
    ts = held_fn(judged)(keys, ACTION, horizon)
    success, failure = cube[:, 1] > 0.0, (cube[:, 1] <= 0.0) & (cube[:, 0] > x_cut)
    assert success.any() and failure.any() and not (success | failure).all()  # the keys split the batch
    np.testing.assert_array_equal(np.asarray(ts.success), success)
    steps = np.asarray(ts.t)
    assert not np.asarray(ts.nan).any() and (steps == np.where(success | failure, 1, horizon)).all()
    groups = sorted(judged.physics.sims.groups.items())   # one per device's chunk
    clock = np.concatenate([g.batch.bind("time") for _, g in groups])   # each simulation's own time
    np.testing.assert_allclose(clock, steps * TICKS * task.mj_model.opt.timestep, rtol=1e-9)


def test_unstable_and_non_finite_simulations_end_alone(lift_c):
    """A blow-up (MuJoCo C warns and resets the data) and a non-finite control each end their simulation
    alone, flagged; the others step on."""
    keys = jax.random.split(jax.random.key(0), 3)
    ts = jax.jit(jax.vmap(lift_c.reset, in_axes=(None, 0, 0)))(lift_c.default_params(), keys, jnp.arange(3))
    sims = lift_c.physics.sims
    group = sims.groups[0]
    group.batch.qvel[1, 0] = 1e12
    ctrl = np.zeros((3, lift_c.mj_model.nu), np.float32)
    ctrl[2, 3] = np.nan
    rows = lambda ctrl: np.concatenate([np.stack([np.arange(3), np.full(3, group.gen), np.ones(3)], 1), ctrl], 1)  # noqa: E731
    out = sims.tick(rows(ctrl))
    assert (out[:, -2] > 0.5).tolist() == [False, True, True]
    time = group.batch.bind("time").copy()
    out = sims.tick(rows(np.zeros_like(ctrl)))
    moved = group.batch.bind("time") - time
    assert (out[:, -2] > 0.5).tolist() == [False, True, True] and moved[0] > 0 and (moved[1:] == 0).all()
    assert np.asarray(ts.data.gen).tolist() == [group.gen] * 3


def test_a_state_whose_simulations_were_started_again_is_refused(lift_c):
    """A C state is a handle on simulations held by the process: stepping it after those ids were started
    again (by another reset) is an error naming why, not a silent step of the newer simulation."""
    reset = jax.jit(lift_c.reset)
    step = jax.jit(lift_c.step)
    p = lift_c.default_params()
    old = reset(p, jax.random.key(0))
    reset(p, jax.random.key(1))  # sim 0 again
    with pytest.raises(Exception, match="started again since this state was made"):
        jax.block_until_ready(step(p, old, ACTION))


def test_the_c_model_is_the_tasks_with_a_sensor():
    """Solver overrides made on the task's model reach the C model, and it steps exactly as the task's own
    model does: only the sensor is added."""
    task = tasks.make("lift", physics={"iterations": 3, "guard_condim": 1}, backend="c")
    m, src = task.physics.sims.model, task.mj_model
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


def test_what_the_c_backend_cannot_run_is_refused_clearly(lift_wa):
    # a hook that reads MJX's contact list, which mujoco C's batch does not return per simulation
    spec = lift_wa.spec._replace(evaluate=lambda m, d, ep, s: (d._impl.contact.dist[0] < 0, 0.0, False))
    with pytest.raises(NotImplementedError, match=r"reads data \['_impl'\].*--backend mjx"):
        base.build(spec, lift_wa.mj_model, "WA", backend="c", sensored=tasks.mj_model("lift", hand_wrench=True))


def test_a_stream_policy_acts_in_closed_loop_as_its_sequence_forward_over_what_it_saw(lift_c):
    """The stream attention in a rollout: from the records of 7 policy steps in mujoco C (context 3, so the
    cache's ring wraps), the sequence forward over each episode's observations, with the policy's own
    previous action, gives the actions that were taken."""
    task, horizon = lift_c, 7
    keys = policy.obs_keys_for(task, task.arch.name)
    cfg = policy.PolicyConfig(arch="WA", obs_keys=keys, dropout=0.0, action_dim=7, layers=2, heads=2, embed=16,
                              hidden=16, context=3, attention="stream")
    params = policy.init(cfg, jax.random.key(1), sum(task.obs_spec()[k].shape[-1] for k in keys))
    params["transformer"]["rel_bias"] = jax.random.normal(jax.random.key(2), params["transformer"]["rel_bias"].shape)
    p = task.default_params()
    actor = rollout.policy_actor(task, p, cfg)
    _, rec = jax.jit(lambda k: rollout.run_episodes(task, lambda _: (p, actor, params), k, horizon=horizon))(
        jax.random.split(jax.random.key(3), 2))
    rec = jax.tree.map(np.asarray, rec)
    assert rec["valid"].all() and not rec["nan"].any()
    motion = rec["u_ticks"][:, :, -1]                       # (n, T, 6): held, each step's new command
    prev = np.concatenate([np.zeros_like(motion[:, :1]), motion[:, :-1]], 1)
    obs = policy.flatten_obs({**rec["obs"], task.arch.action_obs[0]: prev}, cfg.obs_keys)
    seq = jax.vmap(lambda o: policy.denormalize(params, policy.apply(cfg, params, o, jnp.ones(horizon, bool)), o))(obs)
    np.testing.assert_allclose(seq[..., :6], motion, atol=1e-5)
    np.testing.assert_allclose(seq[..., 6], rec["gripper"], atol=1e-5)
    assert np.abs(np.diff(motion, axis=1)).max() > 1e-3    # the policy's actions change as it sees more


def test_a_wide_c_batch_over_two_devices_does_not_deadlock(lift_c):
    """256 environments over the CPU devices: each device's start call carries over 64 KB of model fields,
    which XLA's CPU runtime copies asynchronously; with a callback running on every device the copy once
    waited for a thread the callbacks held. The operands now travel in small pieces
    (``mujoco_c.OPERAND_LIMIT``)."""
    import threading

    n = 256
    per_device = n // jax.local_device_count()
    width = 1 + lift_c.mj_model.nq + lift_c.mj_model.nu + sum(
        getattr(lift_c.mj_model, name).size for name in lift_c.physics.sims.field_names)
    assert per_device * width * 4 > 64 * 1024 or jax.local_device_count() == 1
    done = {}

    def run():
        done["ts"] = jax.block_until_ready(held_fn(lift_c, n=n)(jax.random.split(jax.random.key(0), n), ACTION, 1))

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(timeout=300)
    assert "ts" in done, "the wide C batch did not finish in 300 s (a deadlock)"
    assert (np.asarray(done["ts"].t) == 1).all() and not np.asarray(done["ts"].nan).any()


@pytest.mark.slow  # 100 episodes of each task on both backends: about 15 minutes on 2 cores
@pytest.mark.parametrize("name", sorted(tasks.REGISTRY))
def test_the_scripted_operator_ends_100_episodes_alike_on_both_backends(name):
    """The parity the one core promises: from the same keys, the same episode outcome on >= 95% of 100."""
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(100))
    success = {}
    for backend in ("mjx", "c"):
        task = tasks.make(name, arch="WA", backend=backend)
        fn = collect.collect_batch_fn(task, task.default_params(), tasks.operator(name),
                                      rollout.default_chunk(backend, 100))
        ts, _ = fn(keys, collect.live_scripts(100, task.horizon))
        assert not np.asarray(ts.nan).any(), backend
        success[backend] = np.asarray(ts.success)
    assert success["mjx"].mean() >= 0.95 and success["c"].mean() >= 0.95, {b: s.mean() for b, s in success.items()}
    assert (success["mjx"] == success["c"]).mean() >= 0.95
