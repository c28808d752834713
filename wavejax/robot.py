"""The Panda model and its end-effector kinematics.

The arm is the first seven dofs of every wavejax scene, followed by the two finger slides. Ids are resolved
once, when a scene is loaded, and captured in an immutable :class:`Robot`.
"""

from __future__ import annotations

from importlib import resources
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from wavejax import spatial
from wavejax.physics import mjx as mjx_physics

#: robosuite's initial arm configuration [rad]; each episode adds N(0, 0.02) per joint.
Q_INIT = np.array([0.0, np.pi / 16, 0.0, -np.pi / 2 - np.pi / 3, 0.0, np.pi - 0.2, np.pi / 4])
FINGER_OPEN = 0.04  # finger slide at fully open [m]


def asset_path(name: str) -> str:
    """Absolute path of a model file shipped in ``wavejax/assets``."""
    return str(resources.files("wavejax") / "assets" / name)


#: what the Panda's gripper consists of inside the hand body (panda.xml)
GRIPPER_BODIES = ("left_finger", "right_finger")
GRIPPER_ACTUATORS = ("finger1", "finger2")


#: the contact sensor :func:`load_model` adds with ``hand_wrench=True``
HAND_WRENCH_SENSOR = "hand_wrench"
#: the data field that carries that sensor's 9 values, where data comes from mujoco C (``physics.mujoco_c``)
HAND_CONTACT = "hand_contact"
# its mjtConDataField bits (force, torque, pos), mjtConReduce netforce (3), one result
_HAND_WRENCH_INTPRM = [sum(1 << int(getattr(mujoco.mjtConDataField, f"mjCONDATA_{k}"))
                           for k in ("FORCE", "TORQUE", "POS")), 3, 1]


def load_model(scene: str, tool: str | None = None, hand_wrench: bool = False) -> mujoco.MjModel:
    """Compile a shipped scene, e.g. ``"lift.xml"``.

    Args:
      scene: the scene file in ``wavejax/assets``.
      tool: a tool file in ``wavejax/assets`` (e.g. ``"wiping_tool.xml"``) that replaces the gripper; the
        scene's panda.xml as it is if None (see :func:`tool_spec`).
      hand_wrench: add :data:`HAND_WRENCH_SENSOR`, a contact sensor of the hand's subtree (hand, fingers or
        tool) reduced to the net force: its 9 values are the net force and torque the hand exerts on what it
        touches (world frame) and the force-weighted centroid they act at, for :func:`wrench_from_sensor`.
        Sensors do not change the dynamics; the MJX models go without it (MJX reads its contacts directly).
    """
    if tool is None and not hand_wrench:
        return mujoco.MjModel.from_xml_path(asset_path(scene))
    spec = tool_spec(scene, tool) if tool is not None else mujoco.MjSpec.from_file(asset_path(scene))
    if hand_wrench:
        spec.add_sensor(name=HAND_WRENCH_SENSOR, type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_XBODY, objname="hand", intprm=_HAND_WRENCH_INTPRM)
    return spec.compile()


def wrench_from_sensor(net: jax.Array, tcp_pos: jax.Array) -> jax.Array:
    """(..., 6) :func:`contact_wrench`'s wrench from :data:`HAND_WRENCH_SENSOR`'s (..., 9) values and the TCP
    position (..., 3): the sensor's force and torque are the hand's on the world, so the wrench on the hand
    is their negative, with the moment carried from the centroid to the TCP."""
    force, torque, at = net[..., 0:3], net[..., 3:6], net[..., 6:9]
    return -jnp.concatenate([force, torque + jnp.cross(at - tcp_pos, force)], axis=-1)


def tool_spec(scene: str, tool: str) -> mujoco.MjSpec:
    """The scene with the Panda's gripper swapped for a fixed tool, as an editable ``MjSpec``.

    Removes from the hand body the fingers, their actuators, the hand's own geoms and its fingertip TCP
    site, gives the hand no mass of its own (the gripper housing goes with the gripper), and attaches the
    tool file's body ``"body"`` to the hand flange, its names prefixed ``"tool_"``; the tool's ``"tcp"`` site
    keeps its name. One arm file serves both kinds of scene.
    """
    spec = mujoco.MjSpec.from_file(asset_path(scene))
    hand = spec.body("hand")
    gripper = [spec.actuator(n) for n in GRIPPER_ACTUATORS] + [spec.body(n) for n in GRIPPER_BODIES]
    for element in gripper + list(hand.geoms) + list(hand.sites):
        spec.delete(element)
    hand.mass, hand.inertia, hand.ipos = 0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    tool_file = mujoco.MjSpec.from_file(asset_path(tool))
    hand.add_frame().attach_body(tool_file.body("body"), "tool_", "")
    spec.site("tool_tcp").name = "tcp"
    return spec


class Robot(NamedTuple):
    """Static facts about the Panda inside one compiled scene (plain ints and numpy arrays)."""

    tcp_site: int
    hand_body: int
    root_body: int
    arm_qpos: np.ndarray     # (7,) qpos addresses of the arm joints
    arm_dof: np.ndarray      # (7,) dof addresses
    finger_qpos: np.ndarray  # (2,), or (0,) in a tool scene
    arm_ctrl: np.ndarray     # (7,) actuator ids of the joint motors
    finger_ctrl: np.ndarray  # (2,) actuator ids of the finger position servos, or (0,)
    tau_limit: np.ndarray    # (7,) [N·m]
    robot_geoms: np.ndarray  # (ngeom,) bool: geoms that belong to the hand (and its fingers or tool)


def make_robot(mj_model: mujoco.MjModel) -> Robot:
    """Resolve the Panda's ids in a compiled scene."""
    arm = [mj_model.joint(f"joint{i}") for i in range(1, 8)]
    # A tool scene (see tool_spec) has no fingers: their id arrays are empty.
    has_gripper = all(mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, n) >= 0
                      for n in ("finger_joint1", "finger_joint2"))
    fingers = [mj_model.joint("finger_joint1"), mj_model.joint("finger_joint2")] if has_gripper else []
    finger_ctrl = [mj_model.actuator(n).id for n in GRIPPER_ACTUATORS] if has_gripper else []
    arm_ctrl = np.array([mj_model.actuator(f"motor{i}").id for i in range(1, 8)])
    hand = mj_model.body("hand").id
    # The hand's subtree (hand and fingers, or the tool) is the end effector; MuJoCo numbers a body after its parent.
    in_hand = np.arange(mj_model.nbody) == hand
    for b in range(hand + 1, mj_model.nbody):
        in_hand[b] = in_hand[mj_model.body_parentid[b]]
    return Robot(
        tcp_site=mj_model.site("tcp").id,
        hand_body=hand,
        root_body=int(mj_model.body_rootid[hand]),
        arm_qpos=np.array([j.qposadr[0] for j in arm]),
        arm_dof=np.array([j.dofadr[0] for j in arm]),
        finger_qpos=np.array([j.qposadr[0] for j in fingers], int),
        arm_ctrl=arm_ctrl,
        finger_ctrl=np.array(finger_ctrl, int),
        tau_limit=mj_model.actuator_ctrlrange[arm_ctrl, 1].copy(),
        robot_geoms=in_hand[mj_model.geom_bodyid],
    )


class Kinematics(NamedTuple):
    """End-effector quantities at one instant, world frame, for the TCP site."""

    pos: jax.Array    # (3,) [m]
    quat: jax.Array   # (4,) (w, x, y, z)
    twist: jax.Array  # (6,) linear [m/s], angular [rad/s]
    jac: jax.Array    # (6, 7) TCP Jacobian of the arm dofs, linear rows first
    mass: jax.Array   # (7, 7) arm joint-space inertia [kg·m²]
    bias: jax.Array   # (7,) Coriolis, centrifugal and gravity torques [N·m]
    q: jax.Array      # (7,) arm joints [rad]
    qd: jax.Array     # (7,) [rad/s]


def tcp_jacobian(robot: Robot, d: mjx.Data) -> jax.Array:
    """(6, 7) Jacobian of the TCP site over the arm dofs; needs ``d`` after ``fwd_position``.

    Every arm dof is an ancestor of the hand, so this is MuJoCo's ``mj_jacSite`` restricted to those
    columns, built directly from ``cdof`` without MJX's run-time ancestor mask.
    """
    cdof = d.cdof[robot.arm_dof]                                    # (7, 6): angular, linear
    offset = d.site_xpos[robot.tcp_site] - d.subtree_com[robot.root_body]
    jacp = cdof[:, 3:] + jnp.cross(cdof[:, :3], offset)
    return jnp.concatenate([jacp.T, cdof[:, :3].T], axis=0)


def kinematics(m: mjx.Model, robot: Robot, d: mjx.Data, mass: jax.Array | None = None) -> Kinematics:
    """End-effector state of ``d``; needs ``d`` after ``fwd_position`` and ``fwd_velocity``.

    ``mass`` is the arm's (7, 7) joint-space inertia, taken from ``mjx.full_m(m, d)`` if None; a backend
    passes its own (``physics.mujoco_c``'s comes from C), and then ``d`` need only have the fields read
    here and by :func:`tcp_jacobian`.
    """
    jac = tcp_jacobian(robot, d)
    qd = d.qvel[robot.arm_dof]
    if mass is None:
        mass = mjx.full_m(m, d)[robot.arm_dof[:, None], robot.arm_dof[None, :]]
    return Kinematics(
        pos=d.site_xpos[robot.tcp_site],
        quat=spatial.mat_to_quat(d.site_xmat[robot.tcp_site].reshape(3, 3)),
        twist=jac @ qd,
        jac=jac,
        mass=mass,
        bias=d.qfrc_bias[robot.arm_dof],
        q=d.qpos[robot.arm_qpos],
        qd=qd,
    )


def contact_wrench(m: mjx.Model, robot: Robot, d: mjx.Data) -> jax.Array:
    """Wrench the environment applies to the hand's subtree (6,) [N, N·m about the TCP], world frame.

    The interaction force ``f_e`` of the paper's ablation, from the last solve in ``d``: the
    :data:`HAND_WRENCH_SENSOR`'s values where ``d`` carries :data:`HAND_CONTACT` (data from ``physics.mujoco_c``),
    else MJX's contacts. Either way the moment is about the TCP of ``d``'s own kinematics.
    """
    net = getattr(d, HAND_CONTACT, None)
    if net is not None:
        return wrench_from_sensor(net, d.site_xpos[robot.tcp_site])
    return mjx_physics.contact_wrench(m, robot, d)
