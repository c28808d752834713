"""Wipe: the tool scene, blobs as task state, per-environment friction, early termination, the operator."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from wavejax import collect, policy, robot, rollout, spatial, tasks
from wavejax.physics import mjx as mjx_physics, mujoco_c
from wavejax.tasks import operators
from wavejax.tasks import wipe


@pytest.fixture(scope="module")
def wipe_wa():
    return tasks.make("wipe", arch="WA")


@pytest.fixture(scope="module")
def reset(wipe_wa):
    return jax.jit(wipe_wa.reset)


@pytest.fixture(scope="module")
def step(wipe_wa):
    """The module's jitted step: every test hands it (7,) actions, so it compiles once."""
    return jax.jit(wipe_wa.step)


def _tool_frame(state):
    d = state.data
    return np.asarray(d.site_xpos[0]), np.asarray(d.site_xmat[0]).reshape(3, 3)


def test_tool_scene_replaces_the_gripper():
    m = robot.load_model(wipe.SCENE, tool=wipe.TOOL)
    rb = robot.make_robot(m)
    assert m.nu == 7 and m.nq == 7 and rb.finger_qpos.size == 0 and rb.finger_ctrl.size == 0
    assert m.npair == 1 and m.pair_dim[0] == 4
    # The TCP is the centre of the tool's bottom face; the tool is the end effector's only geom.
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    g = m.geom("tool_box").id
    face = d.geom_xpos[g] + d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 2]
    np.testing.assert_allclose(d.site_xpos[rb.tcp_site], face, atol=1e-9)
    assert np.flatnonzero(rb.robot_geoms).tolist() == [g]
    # The gripper scene is untouched by the tool path.
    lift = robot.load_model("lift.xml")
    assert lift.nu == 9 and robot.make_robot(lift).finger_qpos.size == 2


def test_path_and_friction_sampling():
    r = wipe.default_ranges()
    keys = jax.random.split(jax.random.key(0), 256)
    eps = jax.jit(jax.vmap(lambda k: wipe.make_spec(robot.load_model(wipe.SCENE, tool=wipe.TOOL))
                           .sample_episode(r, k)))(keys)
    blobs = np.asarray(eps.blobs)
    assert blobs.shape == (256, wipe.N_BLOBS, 2)
    assert (np.abs(blobs) < np.asarray(wipe.path_limit(r))).all()
    np.testing.assert_allclose(np.linalg.norm(np.diff(blobs, axis=1), axis=-1), 0.005, atol=1e-5)
    f = np.asarray(eps.friction)
    np.testing.assert_array_equal(f[:, 0], f[:, 1])
    assert (f[:, 0] >= 0.03 - 1e-7).all() and (f[:, 2] >= 0.005 - 1e-7).all()
    # max(0, N(0, sd)): about half the episodes sit exactly at the base value, the rest above it.
    at_base = np.isclose(f[:, 0], 0.03)
    assert 0.35 < at_base.mean() < 0.65 and f[:, 0].max() > 0.3


def test_friction_differs_per_environment_and_reaches_the_contact(wipe_wa, reset):
    p = wipe_wa.default_params()
    keys = jax.random.split(jax.random.key(3), 8)
    states = [reset(p, k) for k in keys]  # the module's jitted reset, one environment at a time
    sampled = np.stack([np.asarray(ts.episode.friction) for ts in states])
    assert len(np.unique(sampled[:, 0])) > 2 and len(np.unique(sampled[:, 2])) > 2
    # What the collision stage handed to the constraint solver: the pair's sampled friction, per env.
    used = np.stack([np.asarray(mjx_physics.contact_friction(ts.data)) for ts in states])  # (8, ncon, 5)
    assert used.shape[1] >= 1
    np.testing.assert_allclose(used, np.broadcast_to(sampled[:, None, :], used.shape), rtol=1e-6)


def test_hovering_wipes_nothing(wipe_wa, reset, step):
    p = wipe_wa.default_params()
    s = reset(p, jax.random.key(0))
    pos, _ = _tool_frame(s)
    # Every blob right under the hovering tool.
    s = s._replace(episode=s.episode._replace(blobs=jnp.tile(jnp.asarray(pos[:2]), (wipe.N_BLOBS, 1))))
    for _ in range(10):
        s = step(p, s, jnp.zeros(7))
    assert not bool(s.task.wiped.any()) and not bool(s.task.contact)
    assert float(s.obs["proportion_wiped"][0]) == 0.0 and not bool(s.done)


def test_pressing_wipes_exactly_the_blobs_under_the_face(wipe_wa, reset, step):
    p = wipe_wa.default_params()
    s = reset(p, jax.random.key(0))
    pos, mat = _tool_frame(s)
    # Blobs on the face's long axis (inside) and beyond its ends and sides (outside), in the tool's frame;
    # the rest far away in a table corner.
    inside = [(-0.05, 0.0), (-0.02, 0.0), (0.0, 0.0), (0.03, 0.0), (0.05, 0.0)]
    outside = [(-0.08, 0.0), (0.08, 0.0), (0.0, 0.045), (0.0, -0.045), (0.08, 0.045)]
    local = np.array(inside + outside)
    xy = pos[:2] + local @ mat[:2, :2].T
    blobs = np.tile(np.array([0.2, 0.35]), (wipe.N_BLOBS, 1))
    blobs[: len(local)] = xy
    s = s._replace(episode=s.episode._replace(blobs=jnp.asarray(blobs, jnp.float32)))
    # Down at about 5 cm/s onto the table, then a gentle push (a wave of -0.3: about 4 N), turning the face
    # level on the way (the initial pose tilts it by 8 degrees).
    for u, n in ((-1.0, 88), (-0.3, 20)):
        for _ in range(n):
            level = spatial.quat_log(spatial.quat_mul(operators.Q_TOOL_DOWN, spatial.quat_conj(s.obs["ee_quat"])))
            s = step(p, s, jnp.concatenate([jnp.array([0.0, 0.0, u]), jnp.clip(20.0 * level, -3.0, 3.0),
                                            jnp.zeros(1)]))
    assert bool(s.task.contact), "the tool never reached the table"
    assert not bool(s.task.arm_touch) and not bool(s.done), (bool(s.task.arm_touch), float(s.task.max_force))
    wiped = np.asarray(s.task.wiped)
    assert wiped[: len(inside)].all() and not wiped[len(inside):].any(), wiped[: len(local)]
    np.testing.assert_allclose(s.obs["proportion_wiped"], len(inside) / wipe.N_BLOBS)
    # Remaining blobs: the corner pile and the five outside ones; the centroid observation says so.
    rest = np.concatenate([xy[len(inside):], blobs[len(local):]])
    np.testing.assert_allclose(s.obs["wipe_centroid"][:2], rest.mean(0), atol=1e-5)


def test_under_face_closed_form():
    face_mat = np.diag([1.0, -1.0, -1.0])   # face down, long side along x
    pos = np.array([0.0, 0.0, wipe.TABLE_TOP + 0.001])
    half = np.array([0.06, 0.025])
    blobs = np.array([[0.0, 0.0], [0.059, 0.024], [0.061, 0.0], [0.0, 0.026]])
    got = wipe.under_face(jnp.asarray(blobs), jnp.asarray(pos), jnp.asarray(face_mat), jnp.asarray(half))
    assert np.asarray(got).tolist() == [True, True, False, False]
    # The same face 1 mm above the blob tops wipes nothing.
    high = pos + np.array([0.0, 0.0, 0.002])
    assert not np.asarray(wipe.under_face(jnp.asarray(blobs), jnp.asarray(high), jnp.asarray(face_mat),
                                          jnp.asarray(half))).any()


def test_arm_on_the_table_ends_the_episode(wipe_wa, reset, step):
    p = wipe_wa.default_params()
    s = reset(p, jax.random.key(0))
    assert not bool(s.task.arm_touch)
    # Shoulder forward, elbow folded: the wrist (link7) goes 3 cm into the table top.
    qpos = s.data.qpos.at[1].set(1.3).at[3].set(-1.5)
    s = s._replace(data=s.data.replace(qpos=qpos))
    s = step(p, s, jnp.zeros(7))
    assert bool(s.task.arm_touch) and bool(s.done) and not bool(s.success)


def _seeker(task):
    """A closed-loop Wipe actor on the observation with the contact wrench: (its observation keys, the
    window's latest observation as a dict, obs -> 6-D command). It levels the tool, heads for the
    remaining dirt and presses, lighter once it feels the table."""
    keys = policy.obs_keys_for(task, "WA", observe_force=True)
    obs0 = jax.eval_shape(task.reset, task.default_params(), jax.random.key(0)).obs
    edges = np.cumsum([0] + [obs0[k].shape[-1] for k in keys])

    def latest(window):
        return {k: window[-1, edges[i]:edges[i + 1]] for i, k in enumerate(keys)}

    def seek(obs):
        level = spatial.quat_log(spatial.quat_mul(operators.Q_TOOL_DOWN, spatial.quat_conj(obs["ee_quat"])))
        toward = jnp.clip(3.0 * obs["tool_to_centroid"][:2], -0.4, 0.4)
        down = jnp.where(obs["force"][2] > 3.0, -0.4, -1.2)
        return jnp.concatenate([toward, down[None], jnp.clip(20.0 * level, -3.0, 3.0)])

    return keys, latest, seek


@pytest.fixture(scope="module")
def wipe_c():
    return tasks.make("wipe", arch="WA", backend="c")


def scripted(task, act, keys_obs):
    """Jitted ``(env keys, horizon) -> final states`` of a scripted actor ``act(_, window, mask)`` on the
    task's backend, as evaluation runs a policy (``horizon`` traced: one program for every one)."""
    p = task.default_params()
    actor = rollout.memory_actor(task, p, policy.window_memory(2, act), keys_obs)

    def run(keys, horizon):
        chunk = rollout.default_chunk(task.backend, keys.shape[0])
        return rollout.batched(lambda k, sims: rollout.run_until_done_batch(
            task, lambda _: (p, actor, None), k, horizon=horizon, sims=sims), keys, chunk, per_chunk=True,
            backend=task.backend)

    return jax.jit(run)


def test_c_backend_keeps_the_task_state_of_an_episode_that_ended(wipe_c):
    """In mujoco C, episodes that end early keep the task state and the arm of the step that ended them,
    while the others step on. The environments whose dirt lies to the tool's +y end with a NaN action
    once the tool presses on the table, with the low-passed tool force still rising, which a further
    update would move. A run of 120 steps and one that stops when the last of them ended agree on them
    exactly."""
    task = wipe_c
    keys, latest, seek = _seeker(task)

    def act(_, window, mask):
        obs = latest(window)
        stop = (obs["force"][2] > 3.0) & (obs["tool_to_centroid"][1] > 0)
        return jnp.where(stop, jnp.nan, seek(obs))

    run = scripted(task, act, keys)
    env_keys = jax.random.split(jax.random.key(5), 4)
    long = run(env_keys, 120)
    ended = np.asarray(long.nan)
    steps = np.asarray(long.t)
    assert ended.any() and not ended.all(), ended  # the keys split the batch
    last = int(steps[ended].max())
    assert last < 110 and (steps[~ended] == 120).all(), steps
    short = run(env_keys, last)
    assert (np.asarray(long.task.force)[ended] > 0).all() and np.isfinite(np.asarray(long.data.qpos)[ended]).all()
    for name, a, b in zip(wipe.WipeState._fields, short.task, long.task):
        np.testing.assert_array_equal(np.asarray(a)[ended], np.asarray(b)[ended], err_msg=name)
    qs, ql = np.asarray(short.data.qpos), np.asarray(long.data.qpos)
    np.testing.assert_array_equal(qs[ended], ql[ended])
    assert (np.abs(ql[~ended] - qs[~ended]).max(-1) > 1e-3).all()  # the others moved on
    assert run._cache_size() == 1


def test_c_backend_wipes_what_mjx_wipes(wipe_wa, wipe_c, reset, step):
    """A closed-loop actor that reads the task observation and the contact wrench ("force"): it levels the
    tool, heads for the remaining dirt and presses, lighter once it feels the table. Run for 5 s with the
    physics in mujoco C (the task state updated every tick, the wrench from the hand's contact sensor) and
    in MJX, from the same resets: the same blobs get wiped, the peak tool force agrees to 1%, and the arm
    ends within 5 mrad."""
    p, horizon = wipe_wa.default_params(), 100
    keys, latest, seek = _seeker(wipe_c)

    def act(_, window, mask):
        return seek(latest(window))

    # two episodes in which this actor wipes within the 5 s (35 and 22 blobs in MJX; many do not yet)
    env_keys = jnp.stack([jax.random.split(jax.random.key(4), 2)[1], jax.random.split(jax.random.key(8), 2)[0]])
    c = scripted(wipe_c, act, keys)(env_keys, horizon)
    assert not np.asarray(c.nan).any() and (np.asarray(c.t) == horizon).all()
    assert not wipe_c.physics.sims.warnings(np.arange(2)).any()
    seek = jax.jit(seek)
    for i, key in enumerate(env_keys):
        s = reset(p, rollout.episode_keys(key)[0])  # as the rollouts reset
        for _ in range(horizon):
            s = step(p, s, jnp.concatenate([seek(s.obs), jnp.zeros(1)]))
        assert not bool(s.nan) and float(s.task.max_force) > 10.0  # it pressed
        wiped, c_wiped = np.asarray(s.task.wiped), np.asarray(c.task.wiped)[i]
        assert wiped.any() and (wiped != c_wiped).sum() <= 1, (wiped.sum(), c_wiped.sum())
        np.testing.assert_allclose(np.asarray(c.task.max_force)[i], s.task.max_force, rtol=0.01)
        np.testing.assert_allclose(np.asarray(c.data.qpos)[i], s.data.qpos, atol=5e-3)


@pytest.mark.slow  # about 30 s; test_c_backend_wipes_what_mjx_wipes checks the peak tool force to 1% by default
def test_c_contact_wrench_is_mjxs_on_the_table(wipe_wa, wipe_c):
    """The tool pressing on the table (the arm let fall under gravity in mujoco C): one tick from the same
    state in C and in MJX gives the same 6-D wrench on the hand, taken as update_task sees it (about the
    TCP at the tick's start), to 1% of the force."""
    keys = jax.random.split(jax.random.key(0), 2)
    ts = jax.jit(jax.vmap(wipe_c.reset, in_axes=(None, 0, 0)))(wipe_c.default_params(), keys, jnp.arange(2))
    sims = wipe_c.physics.sims
    group = sims.groups[0]
    lay = sims.layout
    contact = slice(lay.offsets[lay.names.index(mujoco_c.CONTACT)], lay.offsets[lay.names.index(mujoco_c.CONTACT) + 1])
    tcp = lay.names.index("site_xpos")
    falling = np.ones(2, bool)
    rows = lambda active: np.concatenate([np.stack([np.arange(2), np.full(2, group.gen), active], 1),  # noqa: E731
                                          np.zeros((2, wipe_c.mj_model.nu))], 1)
    for _ in range(2000):  # each arm stops where its tool presses on the table with over 20 N
        out = sims.tick(rows(falling.astype(float)))
        falling &= np.linalg.norm(out[:, contact][:, :3], axis=-1) < 20.0
        if not falling.any():
            break
    start = group.rows()
    qpos, qvel = group.batch.qpos.copy(), group.batch.qvel.copy()
    after = sims.tick(rows(np.ones(2)))
    site = start[:, lay.offsets[tcp]:lay.offsets[tcp + 1]].reshape(2, -1, 3)[:, wipe_c.robot.tcp_site]
    c = np.asarray(robot.wrench_from_sensor(after[:, contact], site))
    phys = wipe_wa.physics

    def mjx_tick(d, episode, q, v):
        m = wipe_wa.spec.episode_model(wipe_wa.model, episode)
        d = phys.sense(m, d.replace(qpos=q, qvel=v))
        d = phys.advance(m, d, jnp.zeros(wipe_wa.mj_model.nu))
        return robot.contact_wrench(m, wipe_wa.robot, d)

    ts_m = jax.jit(jax.vmap(wipe_wa.reset, in_axes=(None, 0)))(wipe_wa.default_params(), keys)
    w = np.asarray(jax.jit(jax.vmap(mjx_tick))(ts_m.data, ts_m.episode, jnp.asarray(qpos, jnp.float32),
                                               jnp.asarray(qvel, jnp.float32)))
    assert not (after[:, -2] > 0.5).any() and (np.abs(w[:, 2]) > 20.0).all(), w  # pressing on the table
    np.testing.assert_allclose(c, w, atol=0.01 * np.abs(w[:, :3]).max())
    del ts


def test_render_helper_paints_the_mask(wipe_wa, reset):
    s = reset(wipe_wa.default_params(), jax.random.key(1))
    m, ids = wipe.render_model()
    d = mujoco.MjData(m)
    wiped = np.zeros(wipe.N_BLOBS, bool)
    wiped[::3] = True
    wipe.paint(m, d, ids, s.data.qpos, s.episode.blobs, wiped)
    np.testing.assert_allclose(m.geom_pos[ids, :2], s.episode.blobs, atol=1e-6)
    np.testing.assert_array_equal(m.geom_rgba[ids, 3] == 0, wiped)
    np.testing.assert_allclose(d.site_xpos[m.site("tcp").id], s.data.site_xpos[0], atol=1e-4)


@pytest.mark.slow  # compiles Wipe's collection: about 1.5 minutes
def test_operator_starts_wiping():
    # Two tables (sliding friction 0.03 and 0.59) for 10 s; the operator reaches the table and
    # wipes without touching it with the arm, pressing too hard or blowing up.
    task = tasks.make("wipe", arch="WA", horizon=200)
    fn = collect.collect_batch_fn(task, task.default_params(), tasks.operator("wipe"), 2)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.array([0, 6]))
    ts, recs = fn(keys, collect.live_scripts(2, task.horizon))
    assert not np.asarray(ts.nan).any() and not np.asarray(ts.task.arm_touch | ts.task.overforce).any()
    assert (np.asarray(ts.task.wiped).mean(1) > 0.1).all(), np.asarray(ts.task.wiped).mean(1)
    assert np.asarray(recs["obs"]["contact"]).any(axis=(1, 2)).all()


@pytest.mark.slow
def test_operator_wipes_the_table():
    # Collection keys 0, 1, 2 and 6: sliding friction 0.03, 0.03, 0.13 and 0.59 (the last one sticks), on a
    # 30 s horizon to keep CI short (the operator needs about 19 s on average).
    task = tasks.make("wipe", arch="WA", horizon=600)
    p = task.default_params()
    fn = collect.collect_batch_fn(task, p, tasks.operator("wipe"), 4)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.array([0, 1, 2, 6]))
    ts, recs = fn(keys, collect.live_scripts(4, task.horizon))
    assert float(ts.episode.friction[3, 0]) > 0.5
    assert not np.asarray(ts.nan).any() and not np.asarray(ts.task.arm_touch).any()
    assert np.asarray(ts.success).sum() >= 3, np.asarray(ts.task.wiped).mean(1)
    # A demo is a dataset like Lift's, without a gripper channel.
    keep = np.flatnonzero(np.asarray(ts.success))
    arrays = collect.demo_arrays(recs, keep)
    np.testing.assert_array_equal(np.asarray(ts.obs["proportion_wiped"])[keep, 0], 1.0)
    seen = arrays["obs/proportion_wiped"][0, : arrays["length"][0], 0]   # what the operator saw, step by step
    assert (np.diff(seen) >= 0).all() and 0.0 == seen[0] < seen[-1] < 1.0
    assert "obs/_task" not in arrays and not any(k.startswith("obs/_") for k in arrays)
