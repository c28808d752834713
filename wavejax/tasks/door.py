"""Door: open a spring-latched door (docs/spec.md §5.3).

The scene (``assets/door.xml``): a door on a hinge (0 to 0.4 rad, damping 0.1) carries a lever handle on a
latch joint (±1.57 rad, spring 1 N·m/rad towards 0, 0.1 N·m of dry friction). A tongue on the latch sits
behind a stop on the frame, so the door opens only once the lever is turned past about 72° (1.25 rad) and
held there while the door is pulled along its arc.

Randomised per episode (:func:`default_ranges`): the door assembly's position in x and y, its yaw about z
(robosuite's range shifted by the -pi/2 of its frame: here yaw 0 faces the robot) and the arm's joints.
Success: the hinge past ``SUCCESS_ANGLE``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wavejax import spatial
from wavejax.tasks.base import TaskSpec

SCENE = "door.xml"
PADDLE_HALF = 0.006          # half thickness of the paddle the fingertips push on [m]
SUCCESS_ANGLE = 0.3          # hinge angle for success [rad]
LATCH_CLEAR = 1.25           # latch angle beyond which the tongue clears the stop (measured in tests) [rad]
HINGE_LIMIT = 0.4            # [rad]

# Geometry a person sees, relative to the observed door position (the "door" site), in the door body's frame
# (x: the door's normal, away from the robot when closed; y: along the door, towards the hinge); checked in make_spec.
HINGE_FROM_DOOR = np.array([0.0, 0.2, 0.0])      # the hinge axis [m]
LATCH_FROM_DOOR = np.array([-0.08, -0.17, 0.0])  # the latch axis on the lever's plane [m]
HANDLE_FROM_LATCH = np.array([-0.04, 0.12, 0.0])  # the handle site (paddle centre) at latch angle 0 [m]


class Ranges(NamedTuple):
    door_xy: jax.Array        # () half-width of the uniform placement in x and y [m]
    door_yaw: jax.Array       # (2,) low, high [rad]
    joint_noise: jax.Array    # () sd of the initial joint noise [rad]


class Episode(NamedTuple):
    frame_pos: jax.Array      # (3,) door frame position [m]
    frame_quat: jax.Array     # (4,) door frame orientation (a yaw)


def default_ranges() -> Ranges:
    return Ranges(door_xy=jnp.float32(0.02), door_yaw=jnp.array([-0.25, 0.0], jnp.float32),
                  joint_noise=jnp.float32(0.02))


def handle_in_door(latch_angle):
    """Handle site relative to the door site, in the door body's frame (3,) [m], at a latch angle [rad].

    The latch axis is the door body's -x: a positive angle turns the lever from +y towards -z.
    """
    c, s = jnp.cos(latch_angle), jnp.sin(latch_angle)
    x, r, _ = HANDLE_FROM_LATCH
    return jnp.asarray(LATCH_FROM_DOOR, jnp.float32) + jnp.stack([x + 0.0 * c, r * c, -r * s])


def _check_geometry(mj_model: mujoco.MjModel) -> None:
    """The constants above must describe the compiled scene; a mismatch names the one that drifted."""
    m = mj_model
    door, latch = m.body("door"), m.body("latch")
    site_door, site_handle = m.site("door"), m.site("handle")
    checks = {  # name: (the constant, the scene's value)
        # the hinge axis is vertical: only where it meets the door site's height matters
        "HINGE_FROM_DOOR": (HINGE_FROM_DOOR, (m.jnt_pos[m.joint("hinge").id] - site_door.pos) * [1, 1, 0]),
        "LATCH_FROM_DOOR": (LATCH_FROM_DOOR, latch.pos - site_door.pos),
        "HANDLE_FROM_LATCH": (HANDLE_FROM_LATCH, site_handle.pos),
    }
    for k, (want, got) in checks.items():
        if not np.allclose(got, want, atol=1e-6):
            raise ValueError(f"door.{k} = {want} but {SCENE} has {got}")
    if not (np.allclose(m.jnt_axis[m.joint("latch").id], [-1, 0, 0]) and np.allclose(door.quat, [1, 0, 0, 0])
            and np.allclose(latch.quat, [1, 0, 0, 0]) and HANDLE_FROM_LATCH[2] == 0.0):
        raise ValueError(f"{SCENE}: the latch axis, door frame or handle site moved; update tasks/door.py")
    if not np.allclose(m.jnt_range[m.joint("hinge").id], [0.0, HINGE_LIMIT]):
        raise ValueError(f"door.HINGE_LIMIT = {HINGE_LIMIT} but {SCENE} has {m.jnt_range[m.joint('hinge').id]}")


def make_spec(mj_model: mujoco.MjModel, horizon: int = 500) -> TaskSpec:
    _check_geometry(mj_model)
    frame_body = mj_model.body("door_frame").id
    frame_pos0 = jnp.asarray(mj_model.body_pos[frame_body], jnp.float32)
    hinge_qpos = int(mj_model.joint("hinge").qposadr[0])
    latch_qpos = int(mj_model.joint("latch").qposadr[0])
    door_site = mj_model.site("door").id
    handle_site = mj_model.site("handle").id
    tcp = mj_model.site("tcp").id

    def sample_episode(r: Ranges, key) -> Episode:
        k_xy, k_yaw = jax.random.split(key)
        xy = jax.random.uniform(k_xy, (2,), minval=-r.door_xy, maxval=r.door_xy)
        yaw = jax.random.uniform(k_yaw, (), minval=r.door_yaw[0], maxval=r.door_yaw[1])
        pos = frame_pos0 + jnp.concatenate([xy, jnp.zeros(1)])
        return Episode(frame_pos=pos, frame_quat=spatial.yaw_quat(yaw))

    def episode_model(m, ep: Episode):
        return m.replace(body_pos=m.body_pos.at[frame_body].set(ep.frame_pos),
                         body_quat=m.body_quat.at[frame_body].set(ep.frame_quat))

    def initial_qpos(qpos0, ep: Episode, q_arm):
        del ep  # door shut, latch level: qpos0
        return qpos0.at[:7].set(q_arm)

    def observe(m, d, ep: Episode, task):
        door, handle, ee = d.site_xpos[door_site], d.site_xpos[handle_site], d.site_xpos[tcp]
        return {
            "door_pos": door,
            "handle_pos": handle,
            "door_to_gripper": door - ee,
            "handle_to_gripper": handle - ee,
            "hinge_qpos": d.qpos[hinge_qpos:hinge_qpos + 1],
            "latch_qpos": d.qpos[latch_qpos:latch_qpos + 1],
        }

    def evaluate(m, d, ep: Episode, task):
        success = d.qpos[hinge_qpos] > SUCCESS_ANGLE
        return success, success.astype(jnp.float32), jnp.bool_(False)

    return TaskSpec(name="door", horizon=horizon, has_gripper=True, default_ranges=default_ranges,
                    sample_episode=sample_episode, episode_model=episode_model, initial_qpos=initial_qpos,
                    observe=observe, evaluate=evaluate)
