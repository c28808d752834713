"""The MJX physics backend: pure, jittable, vmappable; a 2 ms tick split as MuJoCo's ``mj_step1`` / control /
``mj_step2``. Every call into ``mujoco.mjx``'s private parts (``Data._impl``, ``mjx._src``) is here, so that an
MJX upgrade touches this file alone."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from wavejax.physics import Backend

NAME = "mjx"


def put_model(mj_model: mujoco.MjModel) -> mjx.Model:
    """The model on the JAX side (MJX's pure-JAX implementation)."""
    return mjx.put_model(mj_model, impl="jax")


def data_shapes(m: mjx.Model) -> mjx.Data:
    """Shape structs of an environment's data as ``start`` returns it, without tracing the forward pass."""
    return jax.eval_shape(mjx.make_data, m)


def constraint_rows(d: mjx.Data) -> int:
    """The number of constraint rows ``d`` has room for (static)."""
    return int(d._impl.efc_J.shape[0])


class Contacts(NamedTuple):
    """Every contact of the last collision pass, with the force of the last solve (contact frame)."""

    geom: jax.Array    # (n, 2) geom ids; the force acts on geom[1] along +normal
    frame: jax.Array   # (n, 3, 3) rows: normal, then the two tangents
    pos: jax.Array     # (n, 3) [m]
    dist: jax.Array    # (n,) [m]; <= 0 where the contact is active
    force: jax.Array   # (n, 6) force then torque in the contact frame [N, N·m]


def contacts(m: mjx.Model, d: mjx.Data) -> Contacts | None:
    """The contacts of ``d`` and their forces; None where the model has no contact pairs."""
    c = d._impl.contact
    if c.geom.shape[0] == 0:
        return None
    from mujoco.mjx._src import support  # the private module holding contact_force_dim

    # one group per contact dimension in the model (static): condim 3 pairs (Lift) and 4 (Wipe's tool)
    groups = [support.contact_force_dim(m, d, int(dim)) for dim in np.unique(c.dim)]
    ids = np.concatenate([i for _, i in groups])
    return Contacts(geom=c.geom[ids], frame=c.frame[ids].reshape(-1, 3, 3), pos=c.pos[ids], dist=c.dist[ids],
                    force=jnp.concatenate([f for f, _ in groups]))


def contact_friction(d: mjx.Data) -> jax.Array:
    """(ncon, 5) the friction each contact of ``d`` uses."""
    return d._impl.contact.friction


def contact_wrench(m: mjx.Model, robot, d: mjx.Data) -> jax.Array:
    """Wrench the environment applies to the hand (6,) [N, N·m about the TCP], world frame, from MJX's
    contacts and the constraint forces of the last solve (see ``robot.contact_wrench``)."""
    c = contacts(m, d)
    if c is None:
        return jnp.zeros(6)
    hand = jnp.asarray(robot.robot_geoms)
    # the hand gets +f where it is geom[1] (see Contacts), -f where it is geom[0]
    on_hand = (hand[c.geom[:, 1]].astype(c.force.dtype) - hand[c.geom[:, 0]].astype(c.force.dtype))[:, None]
    f_world = jnp.einsum("ni,nij->nj", c.force[:, :3], c.frame) * on_hand
    arm = c.pos - d.site_xpos[robot.tcp_site]
    # condim 4 adds a torsional moment about the normal (zero for condim 3)
    torque = jnp.cross(arm, f_world) + jnp.einsum("ni,nij->nj", c.force[:, 3:], c.frame) * on_hand
    valid = (c.dist <= 0)[:, None]
    return jnp.concatenate([jnp.sum(f_world * valid, 0), jnp.sum(torque * valid, 0)])


def make(mj_model: mujoco.MjModel) -> Backend:
    """The MJX backend of ``mj_model``."""
    m = put_model(mj_model)
    template = mjx.make_data(m)

    def sense(m_ep, d):
        return mjx.fwd_velocity(m_ep, mjx.fwd_position(m_ep, d))

    def start(m_ep, qpos, ctrl, sim=0):
        del sim
        return sense(m_ep, template.replace(qpos=qpos, ctrl=ctrl))

    def advance(m_ep, d, ctrl, active=True):
        del active  # a finished episode's state is frozen by the caller
        d = mjx.fwd_acceleration(m_ep, mjx.fwd_actuation(m_ep, d.replace(ctrl=ctrl)))
        if constraint_rows(d) == 0:
            d = d.replace(qacc=d.qacc_smooth)
        else:
            with jax.named_scope("solve"):
                d = mjx.solve(m_ep, d)
        return mjx.euler(m_ep, d)

    def settle(m_ep, d):
        return mjx.kinematics(m_ep, d)

    def finite(d):
        return jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))

    def arm_mass(m_ep, robot, d):
        return mjx.full_m(m_ep, d)[robot.arm_dof[:, None], robot.arm_dof[None, :]]

    return Backend(NAME, m, start, sense, advance, settle, finite, arm_mass)
