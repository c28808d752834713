"""MJX forward kinematics and the TCP Jacobian against mujoco C."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from wavejax import robot


def test_fk_and_jacobian_match_mujoco_c():
    mj_model = robot.load_model("lift.xml")
    rb = robot.make_robot(mj_model)
    m = mjx.put_model(mj_model, impl="jax")
    rng = np.random.default_rng(0)
    lo, hi = mj_model.jnt_range[:7].T
    qs = rng.uniform(lo, hi, size=(8, 7)).astype(np.float32)

    def fk(q):
        d = mjx.make_data(m).replace(qpos=m.qpos0.at[:7].set(q))
        d = mjx.com_pos(m, mjx.kinematics(m, d))
        return d.site_xpos[rb.tcp_site], d.site_xmat[rb.tcp_site], robot.tcp_jacobian(rb, d), mjx.jac(
            m, d, d.site_xpos[rb.tcp_site], rb.hand_body)

    pos, mat, jac, (jacp_mjx, jacr_mjx) = jax.jit(jax.vmap(fk))(qs)
    d = mujoco.MjData(mj_model)
    for i, q in enumerate(qs):
        d.qpos[:] = mj_model.qpos0
        d.qpos[:7] = q
        mujoco.mj_kinematics(mj_model, d)
        mujoco.mj_comPos(mj_model, d)
        jacp, jacr = np.zeros((3, mj_model.nv)), np.zeros((3, mj_model.nv))
        mujoco.mj_jacSite(mj_model, d, jacp, jacr, rb.tcp_site)
        np.testing.assert_allclose(pos[i], d.site_xpos[rb.tcp_site], atol=1e-5)
        np.testing.assert_allclose(np.asarray(mat[i]).ravel(), d.site_xmat[rb.tcp_site], atol=1e-5)
        np.testing.assert_allclose(jac[i][:3], jacp[:, :7], atol=1e-5)
        np.testing.assert_allclose(jac[i][3:], jacr[:, :7], atol=1e-5)
        np.testing.assert_allclose(np.asarray(jacp_mjx[i]).T, jacp, atol=1e-5)


def test_model_facts():
    mj_model = robot.load_model("lift.xml")
    rb = robot.make_robot(mj_model)
    np.testing.assert_array_equal(rb.tau_limit, [87, 87, 87, 87, 12, 12, 12])
    # Only explicit pairs collide: no geom has contype/conaffinity set.
    assert not np.any(mj_model.geom_contype) and not np.any(mj_model.geom_conaffinity)
    assert mj_model.npair == 6
    np.testing.assert_allclose(mj_model.dof_armature[:7], 5.0 / np.arange(1, 8), rtol=1e-6)


def _wrench_by_contacts(m, d, rb):
    """contact_wrench's sum, in mujoco C: each hand contact's force (mj_contactForce) turned to the world
    frame, signed by which side the hand is on, and its moment about the TCP."""
    w = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        side = float(rb.robot_geoms[c.geom2]) - float(rb.robot_geoms[c.geom1])
        local = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, local)
        frame = c.frame.reshape(3, 3)
        f = local[:3] @ frame * side
        w += np.r_[f, np.cross(c.pos - d.site_xpos[rb.tcp_site], f) + local[3:] @ frame * side]
    return w


@pytest.mark.parametrize("scene,tool", [("lift.xml", None), ("wipe.xml", "wiping_tool.xml")])
def test_hand_wrench_sensor_is_the_sum_over_the_hands_contacts(scene, tool):
    """The contact sensor the mujoco C backend reads, turned into a wrench, is contact_wrench's sum over
    the hand's contacts (fingers and pads, or the condim-4 tool with its torsion), on every step of an
    arm falling onto the table and pressing there; and the sensor leaves the dynamics alone."""
    m = robot.load_model(scene, tool, hand_wrench=True)
    plain = robot.load_model(scene, tool)
    rb = robot.make_robot(m)
    sensor = m.sensor(robot.HAND_WRENCH_SENSOR)
    d, d_plain = mujoco.MjData(m), mujoco.MjData(plain)
    rng = np.random.default_rng(0)
    touching = 0
    for k in range(1500):
        tau = rng.normal(0.0, 5.0, 7) + (np.r_[0, 20, 0, -10, 0, 0, 0] if k > 500 else 0.0)
        d.ctrl[rb.arm_ctrl] = d_plain.ctrl[rb.arm_ctrl] = tau
        mujoco.mj_step(m, d)
        mujoco.mj_step(plain, d_plain)
        net = d.sensordata[sensor.adr[0]:sensor.adr[0] + sensor.dim[0]]
        got = robot.wrench_from_sensor(net, d.site_xpos[rb.tcp_site])
        want = _wrench_by_contacts(m, d, rb)
        np.testing.assert_allclose(got, want, atol=1e-5 * (1 + np.abs(want).max()))  # float32 (JAX)
        touching += np.abs(want[:3]).max() > 1.0
    assert touching > 100, touching
    np.testing.assert_array_equal(d.qpos, d_plain.qpos)
