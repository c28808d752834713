"""Door: the latch mechanism in mujoco C (spring, dry friction, tongue against the stop), MJX against C on a
scripted trajectory of the mechanism, and the task's reset and observation."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from wavejax import tasks
from wavejax.robot import Q_INIT, load_model
from wavejax.tasks import door

DT = 0.002


@pytest.fixture(scope="module")
def mj_model():
    return load_model(door.SCENE)


def _ids(m):
    h, l = m.joint("hinge"), m.joint("latch")
    return h.qposadr[0], h.dofadr[0], l.qposadr[0], l.dofadr[0]


def _simulate(m, seconds, latch0=0.0, latch_torque=lambda t, d: 0.0, hinge_torque=0.0):
    """Step mujoco C with the arm held by gravity compensation; returns (hinge, latch) (T, 2) [rad]."""
    hq, hv, lq, lv = _ids(m)
    d = mujoco.MjData(m)
    d.qpos[:7] = Q_INIT
    d.qpos[lq] = latch0
    mujoco.mj_forward(m, d)
    out = []
    for i in range(int(round(seconds / DT))):
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[:7] = d.qfrc_bias[:7]
        d.qfrc_applied[hv] = hinge_torque
        d.qfrc_applied[lv] = latch_torque(i * DT, d)
        mujoco.mj_step(m, d)
        out.append((d.qpos[hq], d.qpos[lq]))
    return np.array(out)


def _held(m, theta):
    _, _, lq, lv = _ids(m)
    return lambda t, d: 1.0 * theta + 50.0 * (theta - d.qpos[lq]) - 2.0 * d.qvel[lv]


def test_released_latch_springs_back(mj_model):
    # Spring 1 N·m/rad against 0.1 N·m of dry friction: it comes to rest within 0.1 rad of 0.
    traj = _simulate(mj_model, 4.0, latch0=1.45)
    assert np.abs(traj[-500:, 1]).max() < 0.1 + 0.01
    assert traj[:, 1].min() < 0.5  # it did swing back, not creep


def test_torque_below_friction_does_not_turn_the_latch(mj_model):
    # MuJoCo's dry friction is soft: a held torque under it gives a small settling and then a creep of under
    # a mrad per second (measured 0.018 rad after 1 s, 0.85 mrad/s at the end), never the spring's 0.05 rad.
    held = _simulate(mj_model, 1.0, latch_torque=lambda t, d: 0.05)[:, 1]
    assert np.abs(held).max() < 0.025
    assert abs(held[-1] - held[-101]) / 0.2 < 0.002  # [rad/s]
    above = _simulate(mj_model, 1.0, latch_torque=lambda t, d: 0.3)[:, 1]
    assert above[-1] > 0.15  # past friction it turns to where the spring balances (0.2 rad)


@pytest.mark.parametrize("theta", [0.0, 0.6, 1.0, door.LATCH_CLEAR - 0.05, -(door.LATCH_CLEAR - 0.05)])
def test_hinge_stays_shut_while_latched(mj_model, theta):
    traj = _simulate(mj_model, 1.0, latch0=theta, latch_torque=_held(mj_model, theta), hinge_torque=2.0)
    assert traj[:, 0].max() < 0.01  # the tongue meets the stop after 2 mm


@pytest.mark.parametrize("theta", [door.LATCH_CLEAR + 0.05, 1.45, -1.45])
def test_hinge_opens_once_the_latch_is_turned(mj_model, theta):
    traj = _simulate(mj_model, 1.0, latch0=theta, latch_torque=_held(mj_model, theta), hinge_torque=2.0)
    assert traj[-1, 0] > door.SUCCESS_ANGLE


def test_mjx_matches_mujoco_c_on_the_door_mechanism(mj_model):
    # Scripted: the latch torque ramps to 2 N·m over 1 s (past the clearance, then into its limit) while the
    # hinge is pulled with 0.5 N·m all along: the door first rests on the stop, then swings open.
    hq, hv, lq, lv = _ids(mj_model)
    T = 600
    t = np.arange(T) * DT
    latch_tau = np.minimum(2.0 * t, 2.0)
    ref = _simulate(mj_model, T * DT, latch_torque=lambda s, d: min(2.0 * s, 2.0), hinge_torque=0.5)

    m = mjx.put_model(mj_model, impl="jax")
    d0 = mjx.make_data(m).replace(qpos=jnp.asarray(mj_model.qpos0, jnp.float32).at[:7].set(Q_INIT))

    def body(d, tau):
        f = jnp.zeros(m.nv).at[:7].set(d.qfrc_bias[:7]).at[hv].set(0.5).at[lv].set(tau)
        d = mjx.step(m, d.replace(qfrc_applied=f))
        return d, jnp.stack([d.qpos[hq], d.qpos[lq]])

    # The first forward pass inside the jit too: op by op it takes longer than compiling it.
    run = jax.jit(lambda d, x: jax.lax.scan(body, mjx.forward(m, d), x))
    _, got = run(d0, jnp.asarray(latch_tau, jnp.float32))
    got = np.asarray(got)
    assert ref[200, 0] < 0.01 and ref[-1, 0] > 0.05 and ref[-1, 1] > door.LATCH_CLEAR  # the script did both
    np.testing.assert_allclose(got, ref, atol=5e-3)


@pytest.fixture(scope="module")
def door_task():
    return tasks.make("door", arch="WA")


def test_reset_randomises_placement_and_observes_the_door(door_task):
    p = door_task.default_params()
    keys = jax.random.split(jax.random.key(0), 64)
    states = jax.jit(jax.vmap(lambda k: door_task.reset(p, k)))(keys)
    ep = states.episode
    base = door_task.mj_model.body("door_frame").pos
    assert float(jnp.abs(ep.frame_pos[:, :2] - base[:2]).max()) <= 0.02 + 1e-6
    yaw = 2 * jnp.arctan2(ep.frame_quat[:, 3], ep.frame_quat[:, 0])
    assert float(yaw.min()) >= -0.25 - 1e-5 and float(yaw.max()) <= 1e-5 and float(yaw.std()) > 0.03
    obs = states.obs
    assert {k: v.shape[1:] for k, v in obs.items() if k in ("door_pos", "handle_pos", "door_to_gripper",
            "handle_to_gripper", "hinge_qpos", "latch_qpos")} == {
        "door_pos": (3,), "handle_pos": (3,), "door_to_gripper": (3,), "handle_to_gripper": (3,),
        "hinge_qpos": (1,), "latch_qpos": (1,)}
    np.testing.assert_allclose(obs["handle_to_gripper"], obs["handle_pos"] - obs["ee_pos"], atol=1e-6)
    # The operator's view of the door: the handle relative to the door site is the known shape, yawed.
    local = np.asarray(door.handle_in_door(0.0))
    seen = np.asarray(obs["handle_pos"] - obs["door_pos"])
    yaw_seen = np.arctan2(seen[:, 1], seen[:, 0]) - np.arctan2(local[1], local[0])
    np.testing.assert_allclose(yaw_seen, np.asarray(yaw), atol=1e-4)
    assert not bool(jnp.any(states.success))


def _operator_success(task, seeds, chunk):
    """Teleoperated Door episodes (scripted operator, wave channel) for ``seeds``: success (N,), nan (N,)."""
    from wavejax import collect

    fn = collect.collect_batch_fn(task, task.default_params(), tasks.operator("door"), chunk)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.asarray(seeds))
    ts, _ = fn(keys, collect.live_scripts(len(seeds), task.horizon))
    return np.asarray(ts.success), np.asarray(ts.nan)


@pytest.mark.slow  # compiles Door's collection: about 2.5 minutes
def test_operator_opens_the_door(door_task):
    # Two seeds, the whole way (reach, push the lever down, pull the door open).
    success, nan = _operator_success(door_task, [0, 1], chunk=2)
    assert not nan.any() and success.all(), success


@pytest.mark.slow
def test_operator_opens_the_door_on_90_percent_of_100_seeds(door_task):
    out = [_operator_success(door_task, list(range(s, s + 50)), chunk=25) for s in (0, 50)]
    success, nan = np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])
    assert not nan.any() and success.mean() >= 0.9, success.mean()
