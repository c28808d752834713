"""Quaternions and 6-D poses. Quaternions are (w, x, y, z), as MuJoCo writes them."""

from __future__ import annotations

import jax.numpy as jnp


def quat_mul(a, b):
    """Hamilton product ``a (x) b`` of (..., 4) quaternions."""
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conj(q):
    """Conjugate (the inverse of a unit quaternion)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_exp(rotvec):
    """Unit quaternion of a rotation vector [rad] (axis times angle), safe at zero."""
    sq = jnp.sum(rotvec * rotvec, axis=-1, keepdims=True)
    small = sq < 1e-16
    # the norm is guarded too (its derivative is 0/0 at zero), and below 1e-8 rad the series stand in:
    # cos(x/2) -> 1 - x^2/8 and sin(x/2)/x -> 1/2 - x^2/48, so the gradient stays finite
    angle = jnp.sqrt(jnp.where(small, 1.0, sq))
    half = 0.5 * angle
    w = jnp.where(small, 1.0 - sq / 8.0, jnp.cos(half))
    k = jnp.where(small, 0.5 - sq / 48.0, jnp.sin(half) / angle)
    return jnp.concatenate([w, k * rotvec], axis=-1)


def quat_log(q):
    """Rotation vector [rad] of a unit quaternion, taking the short way round (angle in [0, pi])."""
    q = q * jnp.where(q[..., :1] < 0, -1.0, 1.0)
    vec = q[..., 1:]
    s = jnp.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * jnp.arctan2(s, q[..., :1])
    safe = jnp.where(s > 1e-8, s, 1.0)
    return jnp.where(s > 1e-8, angle / safe, 2.0) * vec


def quat_integrate_world(q, w, dt):
    """Integrate orientation under a world-frame angular velocity: ``exp(w dt) (x) q``, renormalised."""
    q = quat_mul(quat_exp(w * dt), q)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def orientation_error(q_ref, q):
    """Orientation error of the impedance law (docs/spec.md §2.4): the vector part of ``q_ref (x) conj(q)``,
    signed so its scalar part is >= 0; for small errors half the rotation vector from ``q`` to ``q_ref`` (world)."""
    dq = quat_mul(q_ref, quat_conj(q))
    return jnp.where(dq[..., :1] < 0, -1.0, 1.0) * dq[..., 1:]


def mat_to_quat(mat):
    """(..., 3, 3) rotation matrix to a (..., 4) unit quaternion with w >= 0 (Shepperd's method)."""
    m = mat
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = jnp.stack([
        jnp.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        jnp.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                   m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        jnp.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                   1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], m[..., 1, 2] + m[..., 2, 1]], -1),
        jnp.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                   1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1),
    ], axis=-2)  # (..., 4 candidates, 4)
    diag = jnp.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def yaw_quat(yaw):
    """Quaternion of a rotation by ``yaw`` [rad] about world z."""
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)


def quat_yaw(q):
    """Rotation about world z of a (w, x, y, z) quaternion's frame [rad], in (-pi, pi]."""
    w, x, y, z = q
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap(a, period):
    """``a`` shifted by a whole number of ``period`` into [-period / 2, period / 2]."""
    return a - period * jnp.round(a / period)
