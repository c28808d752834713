"""Scripted operators: what a person with a SpaceMouse would do, as pure-JAX state machines (docs/spec.md §4.2).

An operator reads the privileged observation at 20 Hz and returns the velocity at which it moves the master
device this policy step (6-D: linear [m/s], angular [rad/s]) and a gripper command in [-1, 1]. It closes
the loop on what it sees of the robot, as a person watching the arm does, never on the master device. The
wave channel lags the device by about a second, so it steers by where the arm is heading: it takes the error
in position from where it expects the arm to be ``lead`` seconds ahead at its current speed. ``gain`` and
``turn_gain`` [1/s] turn an error into device velocity, capped at the episode's speed and ``max_turn`` [rad/s].

Human-like variability is drawn per episode (speed, approach height and offset, grasp depth, dwell) and per
step (tremor, short hesitations), all from explicit keys. The tremor knocks the arm off the path and the
demonstrations show the way back (DART's noise injection, Laskey et al. 2017); the regression averages out
the noise the labels carry. Written for one environment; vmap to batch.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from wavejax import spatial
import wavejax.tasks.door as door_task
import wavejax.tasks.wipe as wipe_task
from wavejax.tasks.base import POLICY_DT
from wavejax.tasks.lift import Q_DOWN, TABLE_TOP, grasp_yaw_error


class Operator(NamedTuple):
    init: Callable[[jax.Array], NamedTuple]                    # key -> operator state
    step: Callable[[NamedTuple, dict, jax.Array], tuple]       # (state, obs, key) -> (vel6, grip, state)


def _velocity(now, before):
    """Rate of change over the last policy step, as the operator judges it from what it saw; 0 on the first
    step (``before`` is NaN until then)."""
    return jnp.where(jnp.isnan(before), 0.0, (now - before) / POLICY_DT)


def _draw(key, n_keys=None, **ranges) -> dict:
    """An operator's per-episode draws, the i-th keyword on the i-th of ``n_keys`` (default: one per keyword)
    keys split from ``key``: a ``range`` draws an int32 from it, ``(low, high)`` or ``(low, high, shape)`` a
    uniform float."""
    out = {}
    for k, (name, r) in zip(jax.random.split(key, n_keys or len(ranges)), ranges.items()):
        if isinstance(r, range):
            out[name] = jax.random.randint(k, (), r.start, r.stop)
        else:
            low, high, *shape = r
            out[name] = jax.random.uniform(k, shape[0] if shape else (), minval=low, maxval=high)
    return out


def _clip_norm(x, limit):
    n = jnp.linalg.norm(x)
    return x * jnp.minimum(1.0, limit / jnp.maximum(n, 1e-9))


class LiftOperatorState(NamedTuple):
    phase: jax.Array       # 0 approach (reach and descend through the funnel), 1 close, 2 lift
    timer: jax.Array       # steps spent in the phase
    pause: jax.Array       # hesitation steps left
    speed: jax.Array       # max linear speed [m/s]
    height: jax.Array      # approach height over the cube while far or misaligned [m]
    offset: jax.Array      # (2,) initial lateral offset of the approach [m]
    grasp_dz: jax.Array    # grasp depth relative to the cube centre [m]
    dwell: jax.Array       # steps holding still while the fingers close
    tremor: jax.Array      # sd of the hand tremor [m/s]
    turn_tremor: jax.Array  # sd of the wrist tremor [rad/s]
    prev_ee: jax.Array     # (3,) end-effector position seen last step, to judge how fast it moves [m]
    prev_quat: jax.Array   # (4,) end-effector orientation seen last step, to judge how fast it turns
    lead: jax.Array        # how far ahead the operator anticipates the arm's motion [s]


def lift_operator(gain: float = 2.5, turn_gain: float = 1.5, max_turn: float = 0.6,
                  hesitation: float = 0.03, close_xy: float = 0.012, close_z: float = 0.015,
                  close_speed: float = 0.03, close_yaw: float = 0.1, funnel_xy: tuple = (0.008, 0.028),
                  funnel_yaw: tuple = (0.04, 0.2), tremor: tuple = (0.04, 0.08),
                  turn_tremor: tuple = (0.1, 0.25)) -> Operator:
    """Reach for the cube while turning to its nearest face, descending as the gripper lines up; close; lift;
    retry if it slips.

    The lead applies to the turn too (without it the wrist overshoots the face and swings for seconds).
    ``hesitation`` is the chance per approach step of a 2-5 step pause; the tremor's sd, ``tremor`` [m/s] and
    ``turn_tremor`` [rad/s], is drawn per episode from those ranges.

    *A funnel, not gated phases.* The height aimed for over the grasp point grows from 0 to ``height`` as the
    sideways offset goes from ``funnel_xy[0]`` to ``funnel_xy[1]`` [m], or the yaw off the cube's face from
    ``funnel_yaw[0]`` to ``funnel_yaw[1]`` [rad]: it descends as it lines up and rises if it drifts, so its
    command is a smooth function of what it sees, which a cloned policy can follow
    (docs/design.md#what-the-lift-quickstart-taught).

    It closes once within ``close_xy`` [m] of the grasp point sideways, ``close_z`` [m] in height and
    ``close_yaw`` [rad] of the face, moving slower than ``close_speed`` [m/s] (the open fingers clear the cube
    by about 2 cm a side), holds still for ``dwell`` steps while the fingers close, then lifts.
    """

    def init(key) -> LiftOperatorState:
        return LiftOperatorState(
            phase=jnp.int32(0), timer=jnp.int32(0), pause=jnp.int32(0),
            prev_ee=jnp.full((3,), jnp.nan), prev_quat=jnp.full((4,), jnp.nan),
            **_draw(key, speed=(0.18, 0.3), height=(0.04, 0.09), offset=(-0.03, 0.03, (2,)),
                    grasp_dz=(-0.002, 0.006), dwell=range(4, 7), tremor=tremor, turn_tremor=turn_tremor,
                    lead=(0.9, 1.2)))

    def step(s: LiftOperatorState, obs: dict, key):
        k_hes, k_len, k_trem = jax.random.split(key, 3)
        ee, cube, quat = obs["ee_pos"], obs["cube_pos"], obs["ee_quat"]
        # Turn to the cube face nearest the current gripper yaw (the cube repeats every 90°).
        yaw_e = spatial.quat_yaw(spatial.quat_mul(quat, spatial.quat_conj(Q_DOWN)))
        yaw_err = grasp_yaw_error(quat, obs["cube_quat"])
        q_t = spatial.quat_mul(spatial.yaw_quat(yaw_e + yaw_err), Q_DOWN)
        rot_err = spatial.quat_log(spatial.quat_mul(q_t, spatial.quat_conj(quat)))
        ee_w = jnp.where(jnp.isnan(s.prev_quat[0]), 0.0,
                         spatial.quat_log(spatial.quat_mul(quat, spatial.quat_conj(s.prev_quat))) / POLICY_DT)

        grasp = cube + jnp.array([0.0, 0.0, 1.0]) * s.grasp_dz
        off_xy = jnp.linalg.norm((grasp - ee)[:2])
        lined_up = jnp.clip(jnp.maximum((off_xy - funnel_xy[0]) / (funnel_xy[1] - funnel_xy[0]),
                                        (jnp.abs(yaw_err) - funnel_yaw[0]) / (funnel_yaw[1] - funnel_yaw[0])),
                            0.0, 1.0)
        approach = grasp + jnp.concatenate([s.offset * jnp.clip(1.0 - s.timer / 20.0, 0.0, 1.0),
                                            (s.height * lined_up)[None]])
        lifted = jnp.concatenate([cube[:2], jnp.array([TABLE_TOP + 0.15])])
        target = jnp.select([s.phase == 0, s.phase == 1], [approach, ee], lifted)
        ee_vel = _velocity(ee, s.prev_ee)
        err = target - ee
        steer = err - s.lead * ee_vel
        at_grasp = ((off_xy < close_xy) & (jnp.abs((grasp - ee)[2]) < close_z) & (jnp.abs(yaw_err) < close_yaw)
                    & (jnp.linalg.norm(ee_vel) < close_speed))
        slipped = jnp.linalg.norm(obs["gripper_to_cube"]) > 0.035

        phase = jnp.select(
            [(s.phase == 0) & at_grasp, (s.phase == 1) & (s.timer >= s.dwell), (s.phase == 2) & slipped],
            [1, 2, 0], s.phase).astype(jnp.int32)
        timer = jnp.where(phase != s.phase, 0, s.timer + 1)
        # Hesitations only while moving freely; a person pauses, looks, then carries on.
        start_pause = (s.pause == 0) & (phase == 0) & (jax.random.uniform(k_hes) < hesitation)
        pause = jnp.where(start_pause, jax.random.randint(k_len, (), 2, 6), jnp.maximum(s.pause - 1, 0))

        k_lin, k_ang = jax.random.split(k_trem)
        lin = _clip_norm(gain * steer, s.speed) + s.tremor * jax.random.normal(k_lin, (3,))
        lin = jnp.where(phase == 1, jnp.zeros(3), lin)
        ang = (_clip_norm(turn_gain * (rot_err - s.lead * ee_w), max_turn)
               + s.turn_tremor * jax.random.normal(k_ang, (3,)))
        vel = jnp.where(pause > 0, jnp.zeros(6), jnp.concatenate([lin, ang]))
        grip = jnp.where(phase >= 1, 1.0, -1.0)
        new = s._replace(phase=phase, timer=timer, pause=pause, prev_ee=ee, prev_quat=quat)
        return vel, grip, new

    return Operator(init=init, step=step)


Q_TOOL_DOWN = jnp.array([0.0, 0.70710678, 0.70710678, 0.0])  # tool face down, long side along world y


class WipeOperatorState(NamedTuple):
    phase: jax.Array       # 0 move at hover height, 1 press down, 2 drag along the path, 3 lift
    timer: jax.Array       # steps spent in the phase
    hop: jax.Array         # bool: stuck once; from then on press, lift, move and press again
    anchor: jax.Array      # (2,) where the tool was when it last moved ``stuck_dist`` while dragging [m]
    pushed: jax.Array      # how far the device was moved sideways since then [m]
    goal: jax.Array        # (2,) where the tool goes down in hop mode, fixed once the press starts [m]
    goal_last: jax.Array   # path index of the last blob that press aims to wipe
    goal_yaw: jax.Array    # yaw of the face for that press [rad]
    speed: jax.Array       # free-space speed limit [m/s]
    drag_speed: jax.Array  # speed limit while dragging [m/s]
    press: jax.Array       # normal force aimed at [N]
    hover: jax.Array       # height over the table when moving between presses [m]
    dwell: jax.Array       # steps a press is held in hop mode
    tremor: jax.Array      # sd of the hand tremor [m/s]
    lead: jax.Array        # how far ahead the operator anticipates the arm's motion [s]
    prev_ee: jax.Array     # (3,) tool position seen last step [m]


def wipe_operator(gain: float = 2.5, turn_gain: float = 1.5, max_turn: float = 0.6, force_gain: float = 0.02,
                  approach: float = 0.05, stamp_blobs: int = 24, stamp_margin: float = 0.007,
                  stuck_push: float = 0.1, stuck_dist: float = 0.01, press_steps: int = 20) -> Operator:
    """Follow the path of blobs pressing the tool down; if it sticks, stamp: press, lift, move, press.

    The operator sees the blobs left on the table (``obs["_episode"]``, ``obs["_task"]``), as a person would.
    It presses by feel, moving the device down at ``force_gain`` [m/s per N] of the contact force's error from
    its aim, and meets the table at ``approach`` [m/s] so that the impact stays well under the 60 N limit.
    Dragging, it heads for a blob a little ahead of the first one left. Once the tool has not moved
    ``stuck_dist`` [m] while the device moved ``stuck_push`` [m] sideways (the tool does not follow on a
    high-friction table; the wave channel's own lag is well under that), it stamps for the rest of the
    episode: lift, move over the centre of the longest run of the next blobs (up to ``stamp_blobs``) that fits
    under the face with ``stamp_margin`` [m] to spare, press until they are gone (or ``press_steps`` steps in
    contact), lift.
    """
    top = wipe_task.TABLE_TOP
    half_w, half_l = 0.025 - stamp_margin, 0.06 - stamp_margin   # the face's half-sizes [m]

    def init(key) -> WipeOperatorState:
        return WipeOperatorState(
            phase=jnp.int32(0), timer=jnp.int32(0), hop=jnp.bool_(False), anchor=jnp.zeros(2),
            pushed=jnp.float32(0.0), goal=jnp.zeros(2), goal_last=jnp.int32(0), goal_yaw=jnp.float32(0.0),
            prev_ee=jnp.full((3,), jnp.nan),
            **_draw(key, speed=(0.15, 0.25), drag_speed=(0.05, 0.09), press=(10.0, 20.0), hover=(0.015, 0.025),
                    dwell=range(3, 7), tremor=(0.0, 0.005), lead=(0.9, 1.2)))

    def step(s: WipeOperatorState, obs: dict, key):
        ep, ts = obs["_episode"], obs["_task"]
        n = ep.blobs.shape[0]
        remaining = ~ts.wiped
        first = jnp.argmax(remaining)
        # A stamp: the face's long side along the path ahead (yaw psi puts it along (-sin psi, cos psi), taken
        # modulo pi), centred on the mean of the longest run of the next blobs whose centres all fit under it.
        ahead = jnp.clip(first + jnp.arange(stamp_blobs), 0, n - 1)
        pts, w = ep.blobs[ahead], remaining[ahead].astype(jnp.float32)
        span = pts[-1] - pts[0]
        psi = spatial.wrap(jnp.arctan2(-span[0], span[1]), jnp.pi)
        along = jnp.stack([-jnp.sin(psi), jnp.cos(psi)])
        across = jnp.stack([jnp.cos(psi), jnp.sin(psi)])
        centres = jnp.cumsum(pts * w[:, None], 0) / jnp.maximum(jnp.cumsum(w), 1.0)[:, None]   # (K, 2)
        rel = pts[None, :, :] - centres[:, None, :]                                           # (K, K, 2)
        fit = (jnp.abs(rel @ across) <= half_w) & (jnp.abs(rel @ along) <= half_l)
        in_run = jnp.arange(stamp_blobs)[None, :] <= jnp.arange(stamp_blobs)[:, None]
        fits = jnp.all(fit | ~in_run | (w[None, :] == 0), axis=1)
        k = jnp.max(jnp.where(fits, jnp.arange(stamp_blobs), 0))
        stamp, stamp_last = centres[k], first + k
        drag_to = ep.blobs[jnp.minimum(first + 3, n - 1)]
        ee = obs["ee_pos"]
        ee_vel = _velocity(ee, s.prev_ee)
        fz = obs["force"][2]
        touching = obs["contact"][0] > 0.5

        goal_xy = jnp.where(s.hop, jnp.where(s.phase == 1, s.goal, stamp), ep.blobs[first])
        goal_xy = jnp.where(s.phase == 2, drag_to, goal_xy)
        err_xy = goal_xy - ee[:2]
        # Starting to drag, the operator heads straight for the table, not for the hover height.
        err_z = top + jnp.where(s.hop, s.hover, 0.3 * s.hover) - ee[2]
        moved = jnp.linalg.norm(ee[:2] - s.anchor) > stuck_dist
        restart = moved | (s.phase != 2)
        anchor = jnp.where(restart, ee[:2], s.anchor)
        pressed = fz > 0.8 * s.press
        stuck = (s.phase == 2) & ~restart & (s.pushed >= stuck_push)

        yaw_goal = jnp.where(s.hop, jnp.where(s.phase == 1, s.goal_yaw, psi), 0.0)
        q_goal = spatial.quat_mul(spatial.yaw_quat(yaw_goal), Q_TOOL_DOWN)
        rot_err = spatial.quat_log(spatial.quat_mul(q_goal, spatial.quat_conj(obs["ee_quat"])))
        # Stamping, the operator goes down as soon as the face is over the goal and turned to it.
        arrived = jnp.where(s.hop, (jnp.linalg.norm(err_xy) < 0.006) & (jnp.linalg.norm(rot_err) < 0.08),
                            (jnp.linalg.norm(err_xy) < 0.015) & (jnp.abs(err_z) < 0.015))
        stamped = (first > s.goal_last) | (s.timer >= press_steps)
        phase = jnp.select(
            [(s.phase == 0) & arrived & (jnp.linalg.norm(ee_vel) < 0.05),
             (s.phase == 1) & touching & s.hop & stamped & (s.timer >= s.dwell),
             (s.phase == 1) & pressed & ~s.hop,
             stuck,
             (s.phase == 3) & ~touching & (ee[2] > top + 0.5 * s.hover)],
            [1, 3, 2, 3, 0], s.phase).astype(jnp.int32)
        hop = s.hop | stuck
        # A press is timed from the first contact.
        timer = jnp.where(phase != s.phase, 0, jnp.where((s.phase == 1) & ~touching, 0, s.timer + 1))
        freeze = (phase == 1) & (s.phase != 1)
        goal = jnp.where(freeze, stamp, s.goal)
        goal_last = jnp.where(freeze, stamp_last, s.goal_last)
        goal_yaw = jnp.where(freeze, psi, s.goal_yaw)

        limit = jnp.where(phase == 2, s.drag_speed, s.speed)
        lat = _clip_norm(gain * (err_xy - s.lead * ee_vel[:2]), limit)
        lat = jnp.where(phase == 3, jnp.zeros(2), lat)
        lat = jnp.where((phase == 1) & s.hop, 0.3 * lat, lat)
        # Vertical: move to the hover height, or press by force: slowly until contact, then on the force error.
        vz_free = jnp.clip(gain * (err_z - s.lead * ee_vel[2]), -s.speed, s.speed)
        vz_press = jnp.where(touching, jnp.clip(-force_gain * (s.press - fz), -0.15, 0.15), -approach)
        vz = jnp.where((phase == 1) | (phase == 2), vz_press, vz_free)
        # Lifting off, the device is pulled straight up (it was pressed well below the tool).
        vz = jnp.where((phase == 3) & touching, s.speed, vz)
        k_trem, = jax.random.split(key, 1)
        lin = jnp.concatenate([lat, vz[None]]) + s.tremor * jax.random.normal(k_trem, (3,))
        ang = _clip_norm(turn_gain * rot_err, max_turn)
        # Only a push made while touching the table counts towards being stuck.
        pushed = jnp.where(restart, 0.0, s.pushed + jnp.linalg.norm(lat) * POLICY_DT * touching)
        new = s._replace(phase=phase, timer=timer, hop=hop, anchor=anchor, pushed=pushed, goal=goal,
                         goal_last=goal_last, goal_yaw=goal_yaw, prev_ee=ee)
        return jnp.concatenate([lin, ang]), jnp.float32(0.0), new

    return Operator(init=init, step=step)


def _yaw_rot(yaw, v):
    """Rotate (3,) ``v`` by ``yaw`` [rad] about world z."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


class DoorOperatorState(NamedTuple):
    phase: jax.Array       # 0 reach above the paddle, 1 descend onto it, 2 settle, 3 push the lever down, 4 pull
    timer: jax.Array       # steps spent in the phase
    pause: jax.Array       # hesitation steps left
    speed: jax.Array       # max linear speed while reaching [m/s]
    standoff: jax.Array    # height above the paddle where the reach ends [m]
    offset: jax.Array      # (3,) initial offset of the reach target [m]
    depth: jax.Array       # fingertips' offset along the door normal from the paddle's centre [m]
    dwell: jax.Array       # steps to settle on the paddle before pushing
    tremor: jax.Array      # sd of the hand tremor [m/s]
    turn_to: jax.Array     # latch angle the operator pushes the lever to and holds [rad]
    turn_speed: jax.Array  # device speed along the lever's arc while pushing it down [m/s]
    pull_speed: jax.Array  # device speed along the door's arc while pulling [m/s]
    prev_ee: jax.Array     # (3,) end-effector position seen last step [m]
    lead: jax.Array        # how far ahead the operator anticipates the arm's motion [s]
    ahead: jax.Array       # (3,) how far the device has run ahead of the hand since the grasp [m]


def door_operator(gain: float = 2.5, turn_gain: float = 0.8, max_turn: float = 0.6,
                  hesitation: float = 0.03, relax: float = 2.0) -> Operator:
    """Reach above the handle's paddle (rising first above its flange), close the hand and set the
    fingertips on the paddle with the fingers along the door, push the lever down past the latch (the
    gripper keeps pointing down) and hold it there while pulling the door along its arc with the fingertips
    hooked behind the flange; start over if the hand comes off.

    It reads the door's pose from the observed door and handle positions and latch angle with the door's
    known shape (``tasks.door``), and reaches steering by the lead. Against the latch spring it moves the
    device at a steady speed instead, along the lever's arc until the lever is down, then along the door's
    arc: through the wave channel the force on the handle grows with how far the device has run ahead of the
    hand (about 75 N/m against a stalled hand at the published gains), so a position servo, which stops the
    device as the hand nears its target, cannot build the 13 N the spring needs at the lever's end. Along the
    lever and the door's normal it keeps the fingertips on the paddle's middle, letting off what the device
    has run ahead of the hand there at ``relax`` [1/s].
    """
    geo_hinge = jnp.asarray(door_task.HINGE_FROM_DOOR, jnp.float32)

    def init(key) -> DoorOperatorState:
        return DoorOperatorState(
            phase=jnp.int32(0), timer=jnp.int32(0), pause=jnp.int32(0), prev_ee=jnp.full((3,), jnp.nan),
            ahead=jnp.zeros(3),
            # a split in 11 for 10 draws: another count would change every draw, so every demonstration of a seed
            **_draw(key, 11, speed=(0.15, 0.25), standoff=(0.06, 0.1), offset=(-0.03, 0.03, (3,)),
                    depth=(-0.005, 0.005), dwell=range(3, 6), tremor=(0.0, 0.01), turn_to=(1.42, 1.52),
                    turn_speed=(0.08, 0.13), pull_speed=(0.05, 0.08), lead=(0.9, 1.2)))

    def step(s: DoorOperatorState, obs: dict, key):
        k_hes, k_len, k_trem = jax.random.split(key, 3)
        ee, door, handle = obs["ee_pos"], obs["door_pos"], obs["handle_pos"]
        latch, hinge = obs["latch_qpos"][0], obs["hinge_qpos"][0]
        # The door's yaw (the hinge's angle included), from the handle seen from the door at this latch angle.
        local = door_task.handle_in_door(latch)
        seen = handle - door
        yaw = jnp.arctan2(seen[1], seen[0]) - jnp.arctan2(local[1], local[0])
        normal = _yaw_rot(yaw, jnp.array([1.0, 0.0, 0.0]))  # into the door
        # Where the handle gives way: along the lever's arc (pushed down) and the door's about the hinge.
        lever_t = _yaw_rot(yaw, jnp.stack([0.0 * latch, -jnp.sin(latch), -jnp.cos(latch)]))
        lever_r = _yaw_rot(yaw, jnp.stack([0.0 * latch, jnp.cos(latch), -jnp.sin(latch)]))
        rel = handle - (door + _yaw_rot(yaw, geo_hinge))
        door_t = jnp.stack([rel[1], -rel[0], 0.0 * rel[0]]) / jnp.maximum(jnp.linalg.norm(rel[:2]), 1e-6)

        # The closed fingertips sit on the paddle's face (it turns with the lever), between flange and door.
        up = -lever_t
        grasp = handle + (door_task.PADDLE_HALF + 0.009) * up + s.depth * normal
        above = handle + s.standoff * jnp.array([0.0, 0.0, 1.0]) + s.depth * normal
        # Coming from in front of the handle, rise above the flange before moving over the paddle.
        low = ee[2] < handle[2] + 0.055
        front = above - jnp.where(low, 0.07, 0.0) * normal + s.offset * jnp.clip(1.0 - s.timer / 20.0, 0.0, 1.0)
        target = jnp.select([s.phase == 0, s.phase == 1], [front, grasp], ee)
        # The grasp's orientation: pointing down, fingers along the door (along the lever at rest).
        q_grip = spatial.quat_mul(spatial.yaw_quat(yaw), Q_DOWN)
        rot_err = spatial.quat_log(spatial.quat_mul(q_grip, spatial.quat_conj(obs["ee_quat"])))

        ee_vel = _velocity(ee, s.prev_ee)
        err = target - ee
        steer = err - s.lead * ee_vel
        dist = jnp.linalg.norm(err)
        aligned = jnp.linalg.norm(rot_err) < 0.06
        lateral = err - jnp.dot(err, up) * up
        slipped = jnp.linalg.norm(grasp - ee) > 0.035
        phase = jnp.select(
            [(s.phase == 0) & (dist < 0.015) & aligned,
             (s.phase == 1) & (jnp.linalg.norm(lateral) < 0.008) & (dist < 0.012) & (jnp.linalg.norm(ee_vel) < 0.03),
             (s.phase == 2) & (s.timer >= s.dwell),
             (s.phase >= 3) & slipped,
             (s.phase == 3) & (latch > s.turn_to - 0.08),
             (s.phase == 4) & (latch < door_task.LATCH_CLEAR) & (hinge < 0.03)],
            [1, 2, 3, 0, 4, 3], s.phase).astype(jnp.int32)
        timer = jnp.where(phase != s.phase, 0, s.timer + 1)
        start_pause = (s.pause == 0) & (phase <= 1) & (jax.random.uniform(k_hes) < hesitation)
        pause = jnp.where(start_pause, jax.random.randint(k_len, (), 2, 6), jnp.maximum(s.pause - 1, 0))

        # Pushing the lever: full speed until it is nearly down, then ease off and hold (a slight give back
        # once it is past the angle wanted; the spring's force stays wound up in the channel).
        push = s.turn_speed * jnp.clip((s.turn_to - latch) / 0.25, -0.3, 1.0)
        # Along the lever and the door's normal: on the paddle's middle, letting off the device's run ahead.
        off = grasp - ee
        keep = sum(gain * jnp.dot(off, u) * u - relax * jnp.dot(s.ahead, u) * u for u in (lever_r, normal))
        pull = jnp.where(hinge < door_task.HINGE_LIMIT - 0.03, s.pull_speed, 0.0)
        lin_reach = _clip_norm(gain * steer, s.speed)
        lin_turn = push * lever_t + keep
        lin_pull = push * lever_t + pull * door_t + gain * jnp.dot(off, lever_r) * lever_r
        lin = jnp.select([phase <= 1, phase == 2, phase == 3], [lin_reach, jnp.zeros(3), lin_turn], lin_pull)
        lin = lin + s.tremor * jax.random.normal(k_trem, (3,))
        ang = _clip_norm(turn_gain * rot_err, max_turn)
        vel = jnp.where(pause > 0, jnp.zeros(6), jnp.concatenate([lin, ang]))
        grip = jnp.where(phase >= 1, 1.0, -1.0)
        moved = jnp.where(jnp.isnan(s.prev_ee), 0.0, ee - s.prev_ee)
        ahead = jnp.where(phase >= 3, s.ahead + vel[:3] * POLICY_DT - moved, jnp.zeros(3))
        new = s._replace(phase=phase, timer=timer, pause=pause, prev_ee=ee, ahead=ahead)
        return vel, grip, new

    return Operator(init=init, step=step)
