"""Scripted operators: what a person with a SpaceMouse would do, as pure-JAX state machines.

An operator reads the privileged observation at 20 Hz and returns the velocity at which it moves the master
device this policy step (6-D: linear [m/s], angular [rad/s]) and a gripper command in [-1, 1]. It closes
the loop on what it sees of the robot, as a person watching the arm does, never on the master device.

Human-like variability is drawn per episode (speed, approach height and offset, grasp depth, dwell) and per
step (tremor, short hesitations), all from explicit keys. Written for one environment; vmap to batch.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from wavejax import spatial
from wavejax.tasks.lift import TABLE_TOP

Q_DOWN = jnp.array([0.0, 1.0, 0.0, 0.0])  # gripper pointing down, fingers along world y


class Operator(NamedTuple):
    init: Callable[[jax.Array], NamedTuple]                    # key -> operator state
    step: Callable[[NamedTuple, dict, jax.Array], tuple]       # (state, obs, key) -> (vel6, grip, state)


def _clip_norm(x, limit):
    n = jnp.linalg.norm(x)
    return x * jnp.minimum(1.0, limit / jnp.maximum(n, 1e-9))


def _yaw_of(quat):
    w, x, y, z = quat
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _wrap(a, period):
    return a - period * jnp.round(a / period)


class LiftOperatorState(NamedTuple):
    phase: jax.Array       # 0 reach above, 1 descend, 2 close, 3 lift
    timer: jax.Array       # steps spent in the phase
    pause: jax.Array       # hesitation steps left
    speed: jax.Array       # max linear speed [m/s]
    height: jax.Array      # approach height over the cube [m]
    offset: jax.Array      # (2,) initial lateral offset of the approach [m]
    grasp_dz: jax.Array    # grasp depth relative to the cube centre [m]
    dwell: jax.Array       # steps to wait with the gripper closing
    tremor: jax.Array      # sd of the hand tremor [m/s]
    attempts: jax.Array    # grasp attempts so far
    prev_ee: jax.Array     # (3,) end-effector position seen last step, to judge how fast it moves [m]
    lead: jax.Array        # how far ahead the operator anticipates the arm's motion [s]


def lift_operator(gain: float = 2.5, turn_gain: float = 1.5, max_turn: float = 0.6,
                  hesitation: float = 0.03) -> Operator:
    """Reach above the cube while turning to its nearest face, descend, close, lift; retry if it slips.

    The wave channel lags the device by about a second (master spring K_m against 2b, then the slave's
    impedance), so, as a person learns to, the operator steers by where the arm is heading: it aims the
    error at the position it expects the arm to reach ``lead`` seconds ahead at its current speed.
    """

    def init(key) -> LiftOperatorState:
        ks = jax.random.split(key, 6)
        return LiftOperatorState(
            phase=jnp.int32(0), timer=jnp.int32(0), pause=jnp.int32(0),
            speed=jax.random.uniform(ks[0], (), minval=0.18, maxval=0.3),
            height=jax.random.uniform(ks[1], (), minval=0.04, maxval=0.09),
            offset=jax.random.uniform(ks[2], (2,), minval=-0.03, maxval=0.03),
            grasp_dz=jax.random.uniform(ks[3], (), minval=-0.002, maxval=0.006),
            dwell=jax.random.randint(ks[4], (), 6, 11),
            tremor=jax.random.uniform(ks[5], (), minval=0.0, maxval=0.01),
            attempts=jnp.int32(0),
            prev_ee=jnp.full((3,), jnp.nan),
            lead=jax.random.uniform(ks[4], (), minval=0.9, maxval=1.2),
        )

    def step(s: LiftOperatorState, obs: dict, key):
        k_hes, k_len, k_trem = jax.random.split(key, 3)
        ee, cube = obs["ee_pos"], obs["cube_pos"]
        # Turn to the cube face nearest the current gripper yaw (the cube repeats every 90°).
        yaw_e = _yaw_of(spatial.quat_mul(obs["ee_quat"], spatial.quat_conj(Q_DOWN)))
        yaw_t = yaw_e + _wrap(_yaw_of(obs["cube_quat"]) - yaw_e, jnp.pi / 2)
        q_t = spatial.quat_mul(spatial.yaw_quat(yaw_t), Q_DOWN)
        rot_err = spatial.quat_log(spatial.quat_mul(q_t, spatial.quat_conj(obs["ee_quat"])))

        above = cube + jnp.concatenate([s.offset * jnp.clip(1.0 - s.timer / 20.0, 0.0, 1.0), s.height[None]])
        grasp = cube + jnp.array([0.0, 0.0, 1.0]) * s.grasp_dz
        lifted = jnp.concatenate([cube[:2], jnp.array([TABLE_TOP + 0.15])])
        target = jnp.select([s.phase == 0, s.phase == 1, s.phase == 2], [above, grasp, ee], lifted)
        ee_vel = jnp.where(jnp.isnan(s.prev_ee), 0.0, (ee - s.prev_ee) / 0.05)
        err = target - ee
        steer = err - s.lead * ee_vel
        aligned = jnp.abs(_wrap(yaw_t - yaw_e, 2 * jnp.pi)) < 0.06
        dist = jnp.linalg.norm(err)
        slipped = jnp.linalg.norm(obs["gripper_to_cube"]) > 0.035

        phase = jnp.select(
            [(s.phase == 0) & (dist < 0.012) & aligned,
             (s.phase == 1) & (jnp.linalg.norm(err[:2]) < 0.006) & (jnp.abs(err[2]) < 0.01)
             & (jnp.linalg.norm(ee_vel) < 0.02),
             (s.phase == 2) & (s.timer >= s.dwell),
             (s.phase == 3) & slipped],
            [1, 2, 3, 0], s.phase).astype(jnp.int32)
        changed = phase != s.phase
        timer = jnp.where(changed, 0, s.timer + 1)
        # Hesitations only while moving freely; a person pauses, looks, then carries on.
        start_pause = (s.pause == 0) & (phase <= 1) & (jax.random.uniform(k_hes) < hesitation)
        pause = jnp.where(start_pause, jax.random.randint(k_len, (), 2, 6), jnp.maximum(s.pause - 1, 0))

        lin = _clip_norm(gain * steer, s.speed) + s.tremor * jax.random.normal(k_trem, (3,))
        lin = jnp.where(phase == 2, jnp.zeros(3), lin)
        ang = _clip_norm(turn_gain * rot_err, max_turn)
        vel = jnp.where(pause > 0, jnp.zeros(6), jnp.concatenate([lin, ang]))
        grip = jnp.where(phase >= 2, 1.0, -1.0)
        new = s._replace(phase=phase, timer=timer, pause=pause, prev_ee=ee,
                         attempts=s.attempts + ((phase == 2) & changed).astype(jnp.int32))
        return vel, grip, new

    return Operator(init=init, step=step)


#: task name -> operator factory
OPERATORS: dict[str, Callable[[], Operator]] = {"lift": lift_operator}


def make(task_name: str) -> Operator:
    try:
        return OPERATORS[task_name]()
    except KeyError:
        raise ValueError(f"no scripted operator for task = {task_name!r}; available: {sorted(OPERATORS)}") from None
