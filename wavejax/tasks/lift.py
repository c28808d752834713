"""Lift: pick up a cube (docs/spec.md §5.2).

Randomised per episode (:func:`default_ranges`): the cube's half-size per axis, its position in x and y and
its yaw, and the arm's joints; mass and inertia scale with the size. Success: the cube's centre more than
``LIFT_HEIGHT`` over the table top.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wavejax import spatial
from wavejax.tasks.base import TaskSpec

TABLE_TOP = 0.8      # [m]
LIFT_HEIGHT = 0.04   # success threshold over the table top [m]
Q_DOWN = jnp.array([0.0, 1.0, 0.0, 0.0])  # gripper pointing down, fingers along world y
SCENE = "lift.xml"


class Ranges(NamedTuple):
    cube_half: jax.Array      # (2,) low, high half-size [m]
    cube_xy: jax.Array        # () half-width of the uniform placement in x and y [m]
    cube_yaw: jax.Array       # (2,) low, high [rad]
    joint_noise: jax.Array    # () sd of the initial joint noise [rad]


class Episode(NamedTuple):
    cube_half: jax.Array      # (3,) [m]
    cube_pos: jax.Array       # (3,) initial centre [m]
    cube_quat: jax.Array      # (4,)


def grasp_yaw_error(ee_quat, cube_quat):
    """The turn about z [rad] that brings the (pointing-down) gripper to the cube's nearest face, in
    [-pi/4, pi/4]: the rotational counterpart of the gripper-to-cube vector.

    Every face is as good to grasp, so only the yaw modulo 90° matters: from the quaternions alone a policy
    would have to learn this saw-tooth of them (8 teeth over the cube's half-angle circle), which a small
    network fits poorly (docs/design.md#what-the-lift-quickstart-taught). The scripted operator turns by it.
    """
    yaw_e = spatial.quat_yaw(spatial.quat_mul(ee_quat, spatial.quat_conj(Q_DOWN)))
    return spatial.wrap(spatial.quat_yaw(cube_quat) - yaw_e, jnp.pi / 2)


def default_ranges() -> Ranges:
    return Ranges(cube_half=jnp.array([0.020, 0.022], jnp.float32), cube_xy=jnp.float32(0.03),
                  cube_yaw=jnp.array([-np.pi, np.pi], jnp.float32), joint_noise=jnp.float32(0.02))


def make_spec(mj_model: mujoco.MjModel, horizon: int = 250) -> TaskSpec:
    cube_geom = mj_model.geom("cube").id
    cube_body = mj_model.body("cube").id
    cube_qpos = mj_model.joint("cube_joint").qposadr[0]
    tcp = mj_model.site("tcp").id
    ref_half = float(mj_model.geom_size[cube_geom, 0])
    ref_mass = float(mj_model.body_mass[cube_body])

    def sample_episode(r: Ranges, key) -> Episode:
        k_size, k_xy, k_yaw = jax.random.split(key, 3)
        half = jax.random.uniform(k_size, (3,), minval=r.cube_half[0], maxval=r.cube_half[1])
        xy = jax.random.uniform(k_xy, (2,), minval=-r.cube_xy, maxval=r.cube_xy)
        yaw = jax.random.uniform(k_yaw, (), minval=r.cube_yaw[0], maxval=r.cube_yaw[1])
        pos = jnp.concatenate([xy, jnp.array([TABLE_TOP]) + half[2:3]])
        return Episode(cube_half=half, cube_pos=pos, cube_quat=spatial.yaw_quat(yaw))

    def episode_model(m, ep: Episode):
        # Mass scales with volume; inertia of a box: m (a^2 + b^2) / 3 for half-sizes a, b.
        mass = ref_mass * jnp.prod(ep.cube_half) / ref_half**3
        h2 = ep.cube_half**2
        inertia = mass * jnp.array([h2[1] + h2[2], h2[0] + h2[2], h2[0] + h2[1]]) / 3.0
        return m.replace(geom_size=m.geom_size.at[cube_geom].set(ep.cube_half),
                         body_mass=m.body_mass.at[cube_body].set(mass),
                         body_inertia=m.body_inertia.at[cube_body].set(inertia))

    def initial_qpos(qpos0, ep: Episode, q_arm):
        qpos = qpos0.at[:7].set(q_arm)
        return qpos.at[cube_qpos:cube_qpos + 3].set(ep.cube_pos).at[cube_qpos + 3:cube_qpos + 7].set(ep.cube_quat)

    def observe(m, d, ep: Episode, task):
        quat = d.xquat[cube_body]
        return {
            "cube_pos": d.xpos[cube_body],
            "cube_quat": quat * jnp.where(quat[0] < 0, -1.0, 1.0),
            "cube_yaw_error": grasp_yaw_error(spatial.mat_to_quat(d.site_xmat[tcp].reshape(3, 3)), quat)[None],
            "gripper_to_cube": d.xpos[cube_body] - d.site_xpos[tcp],
        }

    def evaluate(m, d, ep: Episode, task):
        success = d.xpos[cube_body, 2] > TABLE_TOP + LIFT_HEIGHT
        return success, success.astype(jnp.float32), jnp.bool_(False)

    return TaskSpec(name="lift", horizon=horizon, has_gripper=True, default_ranges=default_ranges,
                    sample_episode=sample_episode, episode_model=episode_model, initial_qpos=initial_qpos,
                    observe=observe, evaluate=evaluate)
