"""Wave variables: pure math, no MuJoCo (docs/spec.md §1).

For a port with velocity ``xd`` and force ``f`` and wave impedance ``b > 0``::

    u = (b*xd + f) / sqrt(2b)      input wave
    v = (b*xd - f) / sqrt(2b)      output (reflected) wave
    f . xd = (u.u - v.v) / 2       power into the port

Wave units are sqrt(W). A 6-D end-effector port stacks a linear part (velocity [m/s], force [N],
impedance ``b_v`` [N·s/m]) and an angular part (angular velocity [rad/s], torque [N·m], impedance ``b_w``
[N·m·s/rad]). Every function here accepts ``b`` as a scalar or as anything that broadcasts against the
last axis, so ``port_impedance(b_v, b_w)`` gives the 6-vector used for such a port.
"""

from __future__ import annotations

import jax.numpy as jnp


def port_impedance(b_v, b_w):
    """(..., 6) impedance of a 6-D port, linear part first, from ``b_v`` [N·s/m] and ``b_w`` [N·m·s/rad], each
    a scalar or (...,)."""
    b_v, b_w = jnp.broadcast_arrays(jnp.asarray(b_v, jnp.float32), jnp.asarray(b_w, jnp.float32))
    return jnp.concatenate([jnp.repeat(b_v[..., None], 3, -1), jnp.repeat(b_w[..., None], 3, -1)], axis=-1)


def to_waves(xd, f, b):
    """Power variables to waves.

    Args:
      xd: port velocity (..., n) [m/s or rad/s].
      f: port force (..., n) [N or N·m].
      b: wave impedance, broadcastable to (..., n) [N·s/m or N·m·s/rad].

    Returns:
      (u, v): input and output waves, each (..., n) [sqrt(W)].
    """
    s = jnp.sqrt(2.0 * b)
    return (b * xd + f) / s, (b * xd - f) / s


def from_waves(u, v, b):
    """Waves to power variables: ``xd = (u + v)/sqrt(2b)``, ``f = sqrt(b/2)(u - v)``.

    Args:
      u, v: input and output waves, each (..., n) [sqrt(W)].
      b: wave impedance, broadcastable to (..., n).

    Returns:
      (xd, f): port velocity and force, each (..., n).
    """
    return (u + v) / jnp.sqrt(2.0 * b), jnp.sqrt(b / 2.0) * (u - v)


def power(u, v):
    """Power into the port, ``(u.u - v.v)/2`` [W], summed over the last axis."""
    return 0.5 * (jnp.sum(u * u, axis=-1) - jnp.sum(v * v, axis=-1))
