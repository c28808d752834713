"""The master side of wave teleoperation (docs/spec.md §4); 6-D vectors stack linear [m] and angular [rad] parts.

A virtual master device is moved by the operator's displacement each tick; a master port, coupled to it by a
spring ``K_m`` and matched to the channel by ``-b xd_md``, sends the wave ``u_m`` to the slave controller and
receives the slave's reflected wave ``v_m`` (no delay: ``u_s = u_m``, ``v_m = v_s``). :func:`master_source`
closes the channel tick by tick, as a command source for ``Task.advance``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from wavejax.controllers import DT


@dataclasses.dataclass(frozen=True)
class MasterConfig:
    """Published master parameters: virtual mass [kg], spring K_m [N/m], device damping D_m [N·s/m]."""

    mass: float = 1.2
    stiffness: float = 150.0
    damping: float = 75.0

    def arrays(self) -> "MasterParams":
        return MasterParams(*(jnp.float32(x) for x in dataclasses.astuple(self)))


class MasterParams(NamedTuple):
    mass: jax.Array
    stiffness: jax.Array
    damping: jax.Array


class MasterState(NamedTuple):
    x_m: jax.Array    # (6,) device position
    xd_m: jax.Array   # (6,) device velocity
    x_md: jax.Array   # (6,) master port position
    xd_md: jax.Array  # (6,) master port velocity
    f_md: jax.Array   # (6,) master port force
    tau_m: jax.Array  # (6,) force felt by the operator's device


def init_master() -> MasterState:
    z = jnp.zeros(6, jnp.float32)
    return MasterState(z, z, z, z, z, z)


def master_tick(p: MasterParams, b: jax.Array, s: MasterState, disp: jax.Array, v_m: jax.Array, dt: float = DT):
    """One 2 ms master step (docs/spec.md §4.1): the device moves by the operator's displacement, pushed back
    by the force it felt last tick; the port's loop ``b xd_md = sqrt(2b) v_m + F_md`` is solved exactly (the
    published one-tick delay there makes the channel unstable), so it reflects none of ``v_m`` into ``u_m``.

    Args:
      p: master parameters.
      b: (6,) wave impedance of the channel.
      s: master state.
      disp: (6,) operator's displacement of the device this tick [m, rad].
      v_m: (6,) wave arriving from the slave (its reflection of the previous tick) [sqrt(W)].

    Returns:
      (u_m (6,) wave sent to the slave, new state).
    """
    sq = jnp.sqrt(2.0 * b)
    x_m = s.x_m + disp - 0.5 * s.tau_m * dt**2 / p.mass
    xd_m = disp / dt - s.tau_m * dt / p.mass
    xd_md = (sq * v_m + p.stiffness * (x_m - s.x_md)) / (2.0 * b)
    u_m = sq * xd_md - v_m
    x_md = s.x_md + xd_md * dt
    f_md = p.stiffness * (x_m - x_md) - b * xd_md
    tau_m = p.damping * xd_m + p.stiffness * (x_m - x_md)
    return u_m, MasterState(x_m, xd_m, x_md, xd_md, f_md, tau_m)


def master_source(p: MasterParams, b: jax.Array, velocity: jax.Array):
    """Command source for ``Task.advance`` (source state: a :class:`MasterState`): the operator moves the
    device at ``velocity`` (6,) [m/s, rad/s] this step, against the slave's wave reflected on the previous
    tick (the controller state's ``cs.v``)."""

    def source(ms: MasterState, cs, k):
        del k
        return master_tick(p, b, ms, velocity * DT, cs.v)

    return source
