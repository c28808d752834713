"""Quaternions and rotations (wavejax.spatial) against MuJoCo C's own (``mju_*``, float64): the Hamilton
product, the exponential and logarithm, rotation matrices, integration under a world-frame angular
velocity; and the closed forms of the conjugate, the orientation error, yaw and wrapping."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wavejax import spatial

N = 16
# Each function jitted: one small program each, where op-by-op dispatch compiles every primitive apart.
mul, conj, exp, log, mat_to_quat, integrate, orientation_error, yaw_quat, quat_yaw, wrap = (jax.jit(getattr(
    spatial, name)) for name in ("quat_mul", "quat_conj", "quat_exp", "quat_log", "mat_to_quat",
                                 "quat_integrate_world", "orientation_error", "yaw_quat", "quat_yaw", "wrap"))


def _quats(seed, n=N):
    """``n`` random unit quaternions (float64, either sign of w)."""
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _mju(fn, shape, *args):
    out = np.zeros(shape)
    fn(out, *args)
    return out


def _mat(q):
    return _mju(mujoco.mju_quat2Mat, 9, q).reshape(3, 3)


def test_product_conjugate_and_rotation_matrices_agree_with_mujoco():
    a, b = _quats(0), _quats(1)
    ab = np.asarray(mul(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)))
    np.testing.assert_allclose(ab, [_mju(mujoco.mju_mulQuat, 4, x, y) for x, y in zip(a, b)], atol=1e-6)
    a_conj = np.asarray(conj(jnp.asarray(a, jnp.float32)))
    np.testing.assert_allclose(a_conj, [_mju(mujoco.mju_negQuat, 4, x) for x in a], atol=1e-7)
    ident = np.asarray(mul(jnp.asarray(a, jnp.float32), jnp.asarray(a_conj)))
    np.testing.assert_allclose(ident, np.broadcast_to([1.0, 0, 0, 0], (N, 4)), atol=1e-6)
    # matrix -> quaternion (w >= 0) on random rotations and on half turns, where trace = -1 and Shepperd's
    # method takes its other branches
    half = np.array([[0.0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0.0, 0.6, 0.8, 0], [1e-4, 0, 0.6, 0.8]])
    q = np.concatenate([a, half / np.linalg.norm(half, axis=-1, keepdims=True)])
    mats = np.stack([_mat(x) for x in q])
    got = np.asarray(mat_to_quat(jnp.asarray(mats, jnp.float32)))
    assert (got[:, 0] >= 0).all()
    np.testing.assert_allclose(got[:N], a * np.where(a[:, :1] < 0, -1.0, 1.0), atol=2e-6)
    for x, y in zip(got, [_mju(mujoco.mju_mat2Quat, 4, m.reshape(-1)) for m in mats]):  # the same rotation
        assert min(np.abs(x - y).max(), np.abs(x + y).max()) < 2e-6
        np.testing.assert_allclose(_mat(x.astype(np.float64)), _mat(y), atol=5e-6)


def test_exponential_and_logarithm_invert_each_other_and_agree_with_mujoco():
    rng = np.random.default_rng(2)
    axis = rng.normal(size=(N, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.linspace(0.0, np.pi - 1e-2, N)
    rotvec = axis * angle[:, None]
    q = np.asarray(exp(jnp.asarray(rotvec, jnp.float32)))
    np.testing.assert_allclose(q, [_mju(mujoco.mju_axisAngle2Quat, 4, x, t) for x, t in zip(axis, angle)],
                               atol=1e-6)
    np.testing.assert_allclose(log(jnp.asarray(q)), rotvec, atol=2e-5)
    np.testing.assert_allclose(log(-jnp.asarray(q)), rotvec, atol=2e-5)  # either sign
    np.testing.assert_allclose([_mju(mujoco.mju_quat2Vel, 3, x, 1.0) for x in q.astype(np.float64)], rotvec,
                               atol=2e-5)
    # at zero: the identity both ways, and next to it the derivative of the small-angle branch
    np.testing.assert_array_equal(exp(jnp.zeros(3)), [1.0, 0, 0, 0])
    np.testing.assert_array_equal(log(jnp.array([1.0, 0, 0, 0])), np.zeros(3))
    jac = jax.jit(jax.jacfwd(spatial.quat_exp))(jnp.array([1e-9, 0.0, 0.0]))
    np.testing.assert_allclose(jac, np.concatenate([np.zeros((1, 3)), 0.5 * np.eye(3)]), atol=1e-7)


def test_the_exponential_has_a_finite_gradient_at_zero():
    """quat_exp's docstring promises it is safe at zero, its comment a finite gradient there."""
    jac = jax.jit(jax.jacrev(spatial.quat_exp))(jnp.zeros(3))
    np.testing.assert_allclose(jac, np.concatenate([np.zeros((1, 3)), 0.5 * np.eye(3)]), atol=1e-7)


def test_integration_in_the_world_frame_is_mujocos_in_the_body_frame():
    """``exp(w dt) (x) q`` for a world angular velocity ``w`` is MuJoCo's body-frame integration of
    ``R(q)^T w``; the result stays a unit quaternion."""
    q, dt = _quats(3), 0.002
    w = np.random.default_rng(4).normal(size=(N, 3)) * 5.0
    got = np.asarray(integrate(jnp.asarray(q, jnp.float32), jnp.asarray(w, jnp.float32), dt))
    want = []
    for x, v in zip(q, w):
        x = x.copy()
        mujoco.mju_quatIntegrate(x, _mat(x).T @ v, dt)
        want.append(x)
    np.testing.assert_allclose(got, want, atol=2e-6)
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=1e-6)


def test_orientation_error_yaw_and_wrap_closed_forms():
    """The orientation error is half the small rotation from ``q`` to ``q_ref`` (the short way round, so
    either sign of either quaternion gives it); a yaw quaternion's yaw is its angle; wrapping moves by
    whole periods into [-period / 2, period / 2]."""
    q = jnp.asarray(_quats(5), jnp.float32)
    small = jnp.asarray(np.random.default_rng(6).normal(size=(N, 3)) * 1e-3, jnp.float32)
    q_ref = mul(exp(small), q)
    np.testing.assert_allclose(orientation_error(q_ref, q), small / 2, atol=2e-6)
    np.testing.assert_allclose(orientation_error(-q_ref, q), small / 2, atol=2e-6)
    np.testing.assert_allclose(orientation_error(q, q), 0.0, atol=1e-6)

    yaw = jnp.linspace(-np.pi + 1e-3, np.pi - 1e-3, 9)
    yq = yaw_quat(yaw)
    np.testing.assert_allclose(quat_yaw(yq.T), yaw, atol=2e-6)
    np.testing.assert_allclose(exp(jnp.stack([0 * yaw, 0 * yaw, yaw], -1)), yq, atol=1e-6)
    # a roll of the frame after the yaw leaves the yaw as it was
    roll = exp(jnp.array([0.3, 0.0, 0.0]))
    np.testing.assert_allclose(quat_yaw(mul(yq, roll).T), yaw, atol=2e-6)

    a = jnp.array([-7.0, -3.2, -0.5, 0.0, 1.5, 3.2, 9.0])
    for period in (2 * np.pi, np.pi / 2):
        w = np.asarray(wrap(a, period))
        assert np.all(np.abs(w) <= period / 2 + 1e-6)
        turns = (np.asarray(a) - w) / period
        np.testing.assert_allclose(turns, np.round(turns), atol=1e-5)
