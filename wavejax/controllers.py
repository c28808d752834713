"""The 500 Hz controller family (docs/spec.md §2). One tick = one 2 ms physics step.

Every controller is a pure function ``tick(gains, state, command, kin) -> (tau, state)``:

* ``gains`` is a :class:`Gains` pytree of arrays, so a scan over gains is a ``vmap``, not a recompile;
* ``state`` is a :class:`ControllerState` (reference pose, reference twist, companion force, last waves);
* ``command`` is the 6-D action for this tick (a wave ``u_r`` [sqrt(W)] or, for motion control, a
  reference twist ``xd_r`` [m/s, rad/s]);
* ``kin`` is the robot's end-effector :class:`~wavejax.robot.Kinematics` at the start of the tick.

All four produce joint torques with bias (gravity + Coriolis) compensation, dynamically consistent
nullspace posture torques towards ``state.q_posture``, and the motor torque limits applied.

The state records the wave port's velocity and force this tick (``xd_port``, ``f_port``) and their waves
(``u``, ``v``), so ``f_port.xd_port == (u.u - v.v)/2`` holds exactly at every tick (docs/spec.md §2.8).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from wavejax import spatial, wave
from wavejax.robot import Kinematics

DT = 0.002  # physics and controller period [s]

LOOPS = ("delayed", "published", "closed_form")

#: damping of the task-space inertia inverse, relative to the Frobenius norm of the mass-weighted Jacobian
#: ``B = L^-1 J^T`` (task_inertia), which lies between its largest singular value and sqrt(6) times it. Over
#: Panda states of Wipe episodes with sigma_min(J) > 0.01, B's condition number was 12 (median) and at most 173:
#: the damping changes Lambda there by at most 6 * (173 * 1e-4)^2 = 2e-3, and by about 1e-5 at the median.
SINGULAR_DAMPING = 1e-4


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains of the controller family; defaults are the published ones (docs/spec.md §2).

    Attributes:
      b_v, b_w: wave impedance, linear [N·s/m] and angular [N·m·s/rad].
      k_v, k_w: impedance stiffness k, linear [N/m] and angular [N·m/rad].
      c: impedance damping on the velocity error [N·s/m] (both parts).
      damping: damping D on the measured velocity in the applied wrench [N·s/m] (both parts).
      d_over_b: the companion damping d as a multiple of b; 1 is the published impedance matching d = b.
      osc_kp: operational-space stiffness [1/s²]; osc_kv its damping [1/s] (critically damped by default).
      osc_companion: OSC companion damping as a multiple of b (published 0.3).
      null_kp: nullspace posture stiffness [1/s²]; null_kv its damping [1/s].
      loop: how the algebraic loop of eq. (5)-(6) is broken (:func:`wave_reference`): "closed_form" (solved
        exactly each tick, the default), "delayed" (the previous tick's companion force, as published) or
        "published" (the same in the published order, unstable at Nyquist). Static: it changes the graph.
    """

    b_v: float = 75.0
    b_w: float = 75.0
    k_v: float = 150.0
    k_w: float = 150.0
    c: float = 0.0
    damping: float = 75.0
    d_over_b: float = 1.0
    osc_kp: float = 70.0
    osc_kv: float = 2.0 * math.sqrt(70.0)
    osc_companion: float = 0.3
    null_kp: float = 10.0
    null_kv: float = 2.0 * math.sqrt(10.0)
    loop: str = "closed_form"

    def __post_init__(self):
        if self.loop not in LOOPS:
            raise ValueError(f"ControllerConfig.loop = {self.loop!r}; allowed: {LOOPS}")
        for name in ("b_v", "b_w"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ControllerConfig.{name} = {getattr(self, name)}; must be > 0")
        for name in ("k_v", "k_w", "c", "damping", "d_over_b", "osc_kp", "osc_kv", "osc_companion",
                     "null_kp", "null_kv"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ControllerConfig.{name} = {getattr(self, name)}; must be >= 0")

    def gains(self) -> "Gains":
        """The numeric gains as a pytree of float32 arrays (``loop`` stays static)."""
        six = lambda lin, ang: jnp.asarray([lin] * 3 + [ang] * 3, jnp.float32)
        b = six(self.b_v, self.b_w)
        return Gains(
            b=b,
            k=six(self.k_v, self.k_w),
            c=six(self.c, self.c),
            damping=six(self.damping, self.damping),
            d=self.d_over_b * b,
            osc_kp=jnp.float32(self.osc_kp),
            osc_kv=jnp.float32(self.osc_kv),
            osc_companion=jnp.float32(self.osc_companion),
            null_kp=jnp.float32(self.null_kp),
            null_kv=jnp.float32(self.null_kv),
        )


class Gains(NamedTuple):
    """Numeric controller gains; per-axis ones are (6,), linear part first. Units as ControllerConfig."""

    b: jax.Array
    k: jax.Array
    c: jax.Array
    damping: jax.Array
    d: jax.Array
    osc_kp: jax.Array
    osc_kv: jax.Array
    osc_companion: jax.Array
    null_kp: jax.Array
    null_kv: jax.Array


class ControllerState(NamedTuple):
    """What the controller carries from tick to tick (world frame)."""

    pos_r: jax.Array    # (3,) reference position x_r [m]
    quat_r: jax.Array   # (4,) reference orientation
    xd_r: jax.Array     # (6,) reference twist of the last tick
    f_r: jax.Array      # (6,) companion force of the last tick
    u: jax.Array        # (6,) wave into the port this tick [sqrt(W)]
    v: jax.Array        # (6,) wave reflected by the port this tick [sqrt(W)]
    xd_port: jax.Array  # (6,) port velocity this tick
    f_port: jax.Array   # (6,) port force this tick
    wrench: jax.Array   # (6,) wrench commanded to the arm this tick [N, N·m]
    q_posture: jax.Array  # (7,) nullspace posture target [rad]


def init_state(kin: Kinematics) -> ControllerState:
    """Controller at rest with its reference on the current end-effector pose."""
    z = jnp.zeros(6, kin.pos.dtype)
    return ControllerState(pos_r=kin.pos, quat_r=kin.quat, xd_r=z, f_r=z, u=z, v=z, xd_port=z, f_port=z,
                           wrench=z, q_posture=kin.q)


# --- pieces shared by the controllers -------------------------------------------------------------

def pose_error(state: ControllerState, kin: Kinematics) -> jax.Array:
    """(6,) reference-minus-actual pose error: position [m], then the quaternion error vector."""
    return jnp.concatenate([state.pos_r - kin.pos, spatial.orientation_error(state.quat_r, kin.quat)])


def integrate_reference(state: ControllerState, xd_r: jax.Array, dt: float) -> ControllerState:
    """Advance the reference pose by the twist ``xd_r`` for ``dt`` (orientation in the world frame)."""
    return state._replace(pos_r=state.pos_r + xd_r[:3] * dt,
                          quat_r=spatial.quat_integrate_world(state.quat_r, xd_r[3:], dt))


def damped_triangular(b: jax.Array, delta) -> jax.Array:
    """Upper-triangular ``R`` (n, n) with ``R^T R = b^T b + delta^2 I`` for ``b`` (m, n), by Householder QR.

    The QR of ``[b; delta I]`` never forms ``b^T b``, which would square the condition number in float32.
    Written out (n reflections over static slices) rather than through ``jnp.linalg.qr`` or ``svd``, so that
    under ``vmap`` it is a few fused elementwise kernels (``docs/performance.md#task-space-inertia``: a batched
    SVD took 38% of a GPU tick). ``delta > 0`` keeps every column nonzero.
    """
    m, n = b.shape
    x = jnp.concatenate([b, delta * jnp.eye(n, dtype=b.dtype)])           # (m + n, n)
    for k in range(n):
        col = x[k:, k]
        norm = jnp.sqrt(jnp.sum(col * col))
        alpha = -jnp.where(col[0] >= 0, 1.0, -1.0) * norm                    # reflect away from col[0]
        v = col.at[0].add(-alpha)
        v = v / jnp.sqrt(jnp.maximum(jnp.sum(v * v), jnp.finfo(b.dtype).tiny))
        x = x.at[k:, k:].add(-2.0 * jnp.outer(v, v @ x[k:, k:]))
    return jnp.triu(x[:n])


def cholesky(a: jax.Array) -> jax.Array:
    """Lower-triangular ``L`` (n, n) with ``L L^T = a`` for a symmetric positive definite ``a``, column by
    column, unrolled like :func:`damped_triangular`: under ``vmap`` on the CPU ``jnp.linalg.cholesky`` is one
    LAPACK call per matrix, slower for the Panda's 7 x 7 (``docs/performance.md#task-space-inertia``).
    """
    n = a.shape[0]
    low = jnp.zeros_like(a)
    for j in range(n):
        d = jnp.sqrt(a[j, j] - jnp.sum(low[j, :j] ** 2))
        low = low.at[j, j].set(d).at[j + 1:, j].set((a[j + 1:, j] - low[j + 1:, :j] @ low[j, :j]) / d)
    return low


def triangular_solve(t: jax.Array, b: jax.Array, lower: bool) -> jax.Array:
    """``x`` with ``t x = b`` for a triangular ``t`` (n, n) and ``b`` (n, k), by substitution (unrolled rows)."""
    n = t.shape[0]
    x = jnp.zeros_like(b)
    for i in (range(n) if lower else range(n - 1, -1, -1)):
        done = slice(0, i) if lower else slice(i + 1, n)
        x = x.at[i].set((b[i] - t[i, done] @ x[done]) / t[i, i])
    return x


def triangular_inverse(r: jax.Array) -> jax.Array:
    """Inverse of an upper-triangular ``r`` (n, n) by back substitution, one row at a time (unrolled)."""
    return triangular_solve(r, jnp.eye(r.shape[0], dtype=r.dtype), lower=False)


@jax.named_scope("task_inertia")
def task_inertia(kin: Kinematics) -> tuple[jax.Array, jax.Array]:
    """End-effector inertia ``Lambda = (J M^-1 J^T)^-1`` (6, 6), damped at singularities, and ``M^-1 J^T`` (7, 6).

    With ``M = L L^T`` and ``B = L^-1 J^T`` (7, 6), ``J M^-1 J^T = B^T B``, and the damped inertia is
    ``Lambda = (B^T B + delta^2 I)^-1`` with ``delta = SINGULAR_DAMPING * |B|_F`` (docs/spec.md §2.3): exact away
    from a singularity, bounded by ``1 / delta^2`` at one: ``R^-1 R^-T`` with ``R`` from :func:`damped_triangular`.

    Why: at the arm's reach boundary (a runaway reference stretching it, as in a Wipe evaluation) ``J`` loses
    rank; there ``J M^-1 J^T`` is singular to float32 (condition 1e8 to 1e10 seen), and ``jnp.linalg.inv``
    returned garbage (entries of 1e9, a nullspace "projector" amplifying 100-fold) and, on a zero pivot, NaN,
    which the torque clip passes through.
    """
    chol = cholesky(kin.mass)
    b = triangular_solve(chol, kin.jac.T, lower=True)          # (7, 6)
    delta = SINGULAR_DAMPING * jnp.sqrt(jnp.sum(b * b))
    r_inv = triangular_inverse(damped_triangular(b, jnp.maximum(delta, jnp.finfo(b.dtype).tiny)))
    # R^-1 R^-T as a broadcast and a sum, not a matmul: under vmap on the CPU a batched (6, 6) product is a
    # GEMM call per matrix (docs/performance.md#c-backend-tick)
    lam = jnp.sum(r_inv[:, None, :] * r_inv[None, :, :], axis=-1)
    minv_jt = triangular_solve(chol.T, b, lower=False)         # L^-T L^-1 J^T
    return 0.5 * (lam + lam.T), minv_jt


def joint_torques(gains: Gains, state: ControllerState, kin: Kinematics, wrench: jax.Array,
                  tau_limit: jax.Array) -> jax.Array:
    """``tau = J^T F + bias + N^T M (kp (q0 - q) - kv qd)``, clipped to the motor limits (7,) [N·m].

    ``N = I - Jbar J`` with ``Jbar = M^-1 J^T Lambda`` is the dynamically consistent nullspace projector,
    so the posture torques do not disturb the end effector.
    """
    lam, minv_jt = task_inertia(kin)
    posture = kin.mass @ (gains.null_kp * (state.q_posture - kin.q) - gains.null_kv * kin.qd)
    # Jbar^T posture = Lambda (M^-1 J^T)^T posture (Lambda is symmetric): matrix-vector products only; forming
    # Jbar would be another batched matmul, a GEMM call per matrix on the CPU (docs/performance.md#c-backend-tick)
    null = posture - kin.jac.T @ (lam @ (minv_jt.T @ posture))
    tau = kin.jac.T @ wrench + kin.bias + null
    return jnp.clip(tau, -tau_limit, tau_limit)


def _finish(gains: Gains, state: ControllerState, kin: Kinematics, xd_port, f_port, wrench, tau_limit):
    """(joint torques of ``wrench``, ``state`` with the port's velocity, force, their waves and the wrench)."""
    u, v = wave.to_waves(xd_port, f_port, gains.b)
    state = state._replace(u=u, v=v, xd_port=xd_port, f_port=f_port, wrench=wrench)
    return joint_torques(gains, state, kin, wrench, tau_limit), state


# --- the four controllers ------------------------------------------------------------------------

def wave_reference(gains: Gains, state: ControllerState, u_r, kin: Kinematics, stiff_fn, damp, loop: str,
                   dt: float):
    """Solve eq. (6), ``b xd_r = sqrt(2b) u_r - f_r``, with a companion force ``f_r = stiff + damp * xd_r``.

    ``stiff_fn(state) -> (6,)`` is the part of ``f_r`` that does not depend on ``xd_r`` (for the impedance
    law ``k e - c xd_e``; for the OSC ``Lambda kp e``), evaluated at the reference pose held in ``state``.
    The three ways of breaking the algebraic loop (docs/spec.md §2.2):

    * ``"closed_form"`` (default): ``xd_r = (sqrt(2b) u_r - stiff) / (b + damp)``, exact within the tick.
    * ``"delayed"``: ``xd_r`` from the previous tick's ``f_r``; then ``f_r`` with the stiffness at the
      reference pose of the start of this tick; then integrate the reference. With ``d = b`` a period-2 mode
      decays only as ``(1 - k dt / 2b)`` per tick (about 1 s): every jump in ``u_r`` rings in ``xd_r`` and
      ``v_r``, and the wave port, pairing ``xd_r`` with last tick's force, is not passive.
    * ``"published"``: as delayed, but the reference is integrated before ``f_r`` is formed. With ``d = b``
      its period-2 mode grows by ``1 + k dt / (2b)`` per tick: ``xd_r`` and ``v`` oscillate without bound.

    Returns:
      (state with the integrated reference and new ``xd_r``, ``f_r``; ``f_port``, the force paired with
      ``xd_r`` in the wave relation this tick).
    """
    s = jnp.sqrt(2.0 * gains.b)
    if loop == "closed_form":
        stiff = stiff_fn(state)
        xd_r = (s * u_r - stiff) / (gains.b + damp)
        f_r = stiff + damp * xd_r
        f_port = f_r
        state = integrate_reference(state, xd_r, dt)
    else:
        f_port = state.f_r
        xd_r = (s * u_r - f_port) / gains.b
        if loop == "published":
            state = integrate_reference(state, xd_r, dt)
            f_r = stiff_fn(state) + damp * xd_r
        else:
            f_r = stiff_fn(state) + damp * xd_r
            state = integrate_reference(state, xd_r, dt)
    return state._replace(xd_r=xd_r, f_r=f_r), f_port


def wave_impedance(gains: Gains, state: ControllerState, u_r: jax.Array, kin: Kinematics, *,
                   tau_limit, loop: str = "closed_form", dt: float = DT):
    """Wave-input impedance control, eq. (5)-(6) (architectures WA and WA_INT).

    Companion force ``f_r = c(xd_r - xd_e) + k(x_r - x_e) + d xd_r`` in the wave relation (see
    :func:`wave_reference` for the loop); applied wrench ``F = -D xd_e + c(xd_r - xd_e) + k(x_r - x_e)``
    at the integrated reference.
    """
    xd_e = kin.twist
    stiff_fn = lambda st: gains.k * pose_error(st, kin) - gains.c * xd_e
    state, f_port = wave_reference(gains, state, u_r, kin, stiff_fn, gains.c + gains.d, loop, dt)
    wrench = -gains.damping * xd_e + gains.c * (state.xd_r - xd_e) + gains.k * pose_error(state, kin)
    return _finish(gains, state, kin, state.xd_r, f_port, wrench, tau_limit)


def wave_osc(gains: Gains, state: ControllerState, u_r: jax.Array, kin: Kinematics, *,
             tau_limit, loop: str = "closed_form", dt: float = DT):
    """Wave-input operational-space control, eq. (7) as published (architecture WA_OSC).

    ``tau = J^T Lambda [kp e - kv xd_e] + bias + nullspace``; the companion force in the wave relation is
    ``f_r = Lambda kp e + osc_companion * b * xd_r``.
    """
    lam, _ = task_inertia(kin)
    stiff_fn = lambda st: lam @ (gains.osc_kp * pose_error(st, kin))
    state, f_port = wave_reference(gains, state, u_r, kin, stiff_fn, gains.osc_companion * gains.b, loop, dt)
    wrench = lam @ (gains.osc_kp * pose_error(state, kin) - gains.osc_kv * kin.twist)
    return _finish(gains, state, kin, state.xd_r, f_port, wrench, tau_limit)


def force_input(gains: Gains, state: ControllerState, u_r: jax.Array, kin: Kinematics, *,
                tau_limit, loop: str = "closed_form", dt: float = DT):
    """Force-input control, eq. (8): ``f_r = sqrt(2b) u_r - b xd_e`` applied as the wrench.

    The port is the end effector itself (velocity ``xd_e``, force ``f_r``), so there is no algebraic loop;
    ``loop`` is accepted for a uniform signature. The reference pose follows the end effector.
    """
    del loop
    f_r = jnp.sqrt(2.0 * gains.b) * u_r - gains.b * kin.twist
    state = state._replace(pos_r=kin.pos, quat_r=kin.quat, xd_r=kin.twist, f_r=f_r)
    return _finish(gains, state, kin, kin.twist, f_r, f_r, tau_limit)


def motion_impedance(gains: Gains, state: ControllerState, xd_r: jax.Array, kin: Kinematics, *,
                     tau_limit, loop: str = "closed_form", dt: float = DT):
    """Motion-input impedance control (architecture MA): the command is the reference twist ``xd_r``.

    ``x_r`` integrates ``xd_r`` and the same impedance law as :func:`wave_impedance` applies. The companion
    force ``f_r = c(xd_r - xd_e) + k e + d xd_r`` is recorded with its waves for logging and observation.
    """
    del loop
    xd_e = kin.twist
    state = integrate_reference(state, xd_r, dt)
    e = pose_error(state, kin)
    f_r = gains.c * (xd_r - xd_e) + gains.k * e + gains.d * xd_r
    wrench = -gains.damping * xd_e + gains.c * (xd_r - xd_e) + gains.k * e
    return _finish(gains, state._replace(xd_r=xd_r, f_r=f_r), kin, xd_r, f_r, wrench, tau_limit)


Controller = Callable[..., tuple]

#: controller name -> tick function; the architectures in wavejax.architectures pick from these.
CONTROLLERS: dict[str, Controller] = {
    "wave_impedance": wave_impedance,
    "wave_osc": wave_osc,
    "force_input": force_input,
    "motion_impedance": motion_impedance,
}
