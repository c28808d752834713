"""MJX forward kinematics and the TCP Jacobian against mujoco C."""

import jax
import mujoco
import numpy as np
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
