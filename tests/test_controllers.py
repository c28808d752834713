"""The controller family against docs/spec.md §2: a NumPy transcription, closed-form cases and invariants.

A 6-D point mass (seven joints, the seventh redundant) gives a plant where the algebra is exact; the Panda
checks follow in the task-level tests below.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import controllers, wave
from wavejax.controllers import ControllerConfig
from wavejax.robot import Kinematics

BIG = jnp.full(7, 1e6)


# --- a 6-D point-mass plant ------------------------------------------------------------------------

J_PM = jnp.concatenate([jnp.eye(6), jnp.zeros((6, 1))], axis=1)
M_PM = jnp.diag(jnp.array([2.0, 2.0, 2.0, 0.5, 0.5, 0.5, 1.0]))


def _pm_kin(q, qd, pos, quat):
    return Kinematics(pos=pos, quat=quat, twist=J_PM @ qd, jac=J_PM, mass=M_PM, bias=jnp.zeros(7), q=q, qd=qd)


def _quat_int(q, w, dt):
    from wavejax import spatial
    return spatial.quat_integrate_world(q, w, dt)


@functools.partial(jax.jit, static_argnames=("name", "loop", "dt"))
def simulate_point_mass(gains, us, name="wave_impedance", loop="delayed", dt=0.002):
    """Run controller + point mass over waves ``us`` (T, 6); returns per-tick records."""
    ctrl = controllers.CONTROLLERS[name]
    q0, pos0, quat0 = jnp.zeros(7), jnp.zeros(3), jnp.array([1.0, 0, 0, 0])
    cs = controllers.init_state(_pm_kin(q0, jnp.zeros(7), pos0, quat0))

    def tick(carry, u):
        q, qd, pos, quat, cs = carry
        kin = _pm_kin(q, qd, pos, quat)
        tau, cs = ctrl(gains, cs, u, kin, tau_limit=BIG, loop=loop, dt=dt)
        qd = qd + dt * jnp.linalg.solve(M_PM, tau)
        q = q + dt * qd
        tw = J_PM @ qd
        return (q, qd, pos + dt * tw[:3], _quat_int(quat, tw[3:], dt), cs), {
            "u": cs.u, "v": cs.v, "xd": cs.xd_port, "f": cs.f_port, "pos": pos, "twist": kin.twist}

    _, rec = jax.lax.scan(tick, (q0, jnp.zeros(7), pos0, quat0, cs), us)
    return rec


GAINS = ControllerConfig().gains()
WAVE_CONTROLLERS = [("wave_impedance", "delayed"), ("wave_impedance", "closed_form"),
                    ("wave_impedance", "published"), ("wave_osc", "delayed"), ("wave_osc", "closed_form"),
                    ("force_input", "delayed")]


def _smooth_waves(key, T, scale=2.0):
    # Piecewise-constant waves, changed every 25 ticks as a 20 Hz policy would.
    steps = jax.random.normal(key, (T // 25 + 1, 6)) * scale
    return jnp.repeat(steps, 25, axis=0)[:T]


@pytest.mark.parametrize("name,loop", WAVE_CONTROLLERS)
def test_power_identity_every_tick(name, loop):
    rec = simulate_point_mass(GAINS, _smooth_waves(jax.random.key(0), 500), name=name, loop=loop)
    p_waves = wave.power(rec["u"], rec["v"])
    p_port = jnp.sum(rec["f"] * rec["xd"], -1)
    np.testing.assert_allclose(p_waves, p_port, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("loop", ["delayed", "closed_form"])
def test_free_space_steady_velocity(loop):
    # Derivation (c = 0): at steady state the robot feels no net force, k e = D xd_e, and x_r moves with
    # x_e, so f_r = k e + b xd_r = (D + b) xd; eq. (6) b xd = sqrt(2b) u - f_r gives
    # xd = sqrt(2b) u / (2b + D).
    u = 1.0
    us = jnp.zeros((3000, 6)).at[:, 0].set(u)
    rec = simulate_point_mass(GAINS, us, loop=loop)
    b, D = 75.0, 75.0
    expected = np.sqrt(2 * b) * u / (2 * b + D)
    # Discretisation moves the fixed point by O(k dt / b) = 0.2 %.
    np.testing.assert_allclose(np.mean(rec["twist"][-500:, 0]), expected, rtol=3e-3)
    np.testing.assert_allclose(np.asarray(rec["twist"][-500:, 1:]), 0.0, atol=1e-6)


def test_published_order_has_growing_nyquist_mode():
    # The published order (integrate, then form f_r) grows a period-2 mode by ~(1 + k dt / 2b) per tick.
    us = jnp.zeros((2000, 6)).at[:, 0].set(1.0)
    rec = simulate_point_mass(GAINS, us, loop="published")
    alt = np.abs(np.diff(np.asarray(rec["xd"][:, 0])))
    assert alt[-100:].mean() > 3 * alt[100:200].mean()
    rec = simulate_point_mass(GAINS, us, loop="delayed")
    alt = np.abs(np.diff(np.asarray(rec["xd"][:, 0])))
    assert alt[-100:].mean() < 0.2 * alt[100:200].mean()


def test_closed_form_and_delayed_converge_as_dt_shrinks():
    errors = []
    for dt in (0.004, 0.002, 0.001):
        T = int(round(2.0 / dt))
        t = np.arange(T) * dt
        us = jnp.asarray(np.stack([np.sin(2 * t), np.cos(3 * t), 0.5 * np.sin(t), 0.3 * np.sin(2 * t),
                                   0.2 * np.cos(t), 0.1 * np.sin(5 * t)], -1), jnp.float32)
        a = simulate_point_mass(GAINS, us, loop="delayed", dt=dt)
        b = simulate_point_mass(GAINS, us, loop="closed_form", dt=dt)
        errors.append(float(np.max(np.abs(a["pos"] - b["pos"]))))
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.6 * errors[1] and errors[1] < 0.6 * errors[0]


@pytest.mark.parametrize("name", ["wave_impedance", "wave_osc"])
def test_wave_channel_is_passive(name):
    # Over random wave sequences, the energy returned (v.v/2) never exceeds the energy put in (u.u/2).
    for seed in range(3):
        us = _smooth_waves(jax.random.key(seed), 2000, scale=3.0)
        rec = simulate_point_mass(GAINS, us, name=name, loop="closed_form")
        energy = np.cumsum(np.asarray(wave.power(rec["u"], rec["v"]))) * 0.002
        assert energy.min() >= -1e-4, energy.min()


def test_delayed_loop_port_is_not_passive():
    # Why closed_form is the default: pairing xd_r with last tick's force lets the period-2 mode draw
    # energy out of the wave port, although the mean motion is the same.
    us = _smooth_waves(jax.random.key(0), 2000, scale=3.0)
    delayed = simulate_point_mass(GAINS, us, loop="delayed")
    exact = simulate_point_mass(GAINS, us, loop="closed_form")
    assert np.cumsum(np.asarray(wave.power(delayed["u"], delayed["v"])))[-1] * 0.002 < -1.0
    np.testing.assert_allclose(delayed["twist"], exact["twist"], atol=2e-3)


# --- NumPy transcription of docs/spec.md §2 ------------------------------------------------------------------

def _np_qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def _np_qexp(w):
    a = np.linalg.norm(w)
    if a < 1e-12:
        return np.array([1.0, 0, 0, 0])
    return np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * w / a])


def _np_err(q_r, q):
    dq = _np_qmul(q_r, q * np.array([1, -1, -1, -1]))
    return np.sign(dq[0] if dq[0] != 0 else 1.0) * dq[1:]


def _np_wave_impedance(g, st, u, kin, loop, dt=0.002):
    b, k, c, D, d = (np.asarray(x, np.float64) for x in (g.b, g.k, g.c, g.damping, g.d))
    s = np.sqrt(2 * b)
    xd_e = kin["J"] @ kin["qd"]
    err = lambda st: np.concatenate([st["pos_r"] - kin["pos"], _np_err(st["quat_r"], kin["quat"])])
    if loop == "delayed":
        f_port = st["f_r"]
        xd_r = (s * u - f_port) / b
        f_r = c * (xd_r - xd_e) + k * err(st) + d * xd_r
    else:
        e0 = err(st)
        xd_r = (s * u + c * xd_e - k * e0) / (b + c + d)
        f_r = c * (xd_r - xd_e) + k * e0 + d * xd_r
        f_port = f_r
    q_r = _np_qmul(_np_qexp(xd_r[3:] * dt), st["quat_r"])
    st = dict(st, pos_r=st["pos_r"] + xd_r[:3] * dt, quat_r=q_r / np.linalg.norm(q_r), f_r=f_r)
    F = -D * xd_e + c * (xd_r - xd_e) + k * err(st)
    J, M = kin["J"], kin["M"]
    Minv = np.linalg.inv(M)
    lam = np.linalg.inv(J @ Minv @ J.T)
    N = np.eye(7) - Minv @ J.T @ lam @ J
    posture = M @ (float(g.null_kp) * (st["q0"] - kin["q"]) - float(g.null_kv) * kin["qd"])
    tau = J.T @ F + kin["bias"] + N.T @ posture
    v = s * xd_r - u
    return np.clip(tau, -kin["limit"], kin["limit"]), st, v


@pytest.mark.parametrize("loop", ["delayed", "closed_form"])
def test_numpy_transcription_agrees_tick_by_tick(lift_wa, lift_reset, loop):
    from mujoco import mjx
    from wavejax import robot

    task = lift_wa
    params = task.default_params()
    s0 = lift_reset(params, jax.random.key(3))
    d = s0.data.replace(qvel=s0.data.qvel.at[:7].set(jnp.array([0.1, -0.2, 0.15, 0.1, -0.3, 0.2, 0.1])))
    # jitted: op by op, MJX's forward stages take far longer to dispatch than to compile once
    kin = jax.jit(lambda d: robot.kinematics(task.model, task.robot,
                                             mjx.fwd_velocity(task.model, mjx.fwd_position(task.model, d))))(d)
    limit = jnp.asarray(task.robot.tau_limit, jnp.float32)
    tick = jax.jit(lambda cs, u: controllers.wave_impedance(params.gains, cs, u, kin, tau_limit=limit, loop=loop))
    kin_np = {"pos": np.asarray(kin.pos, np.float64), "quat": np.asarray(kin.quat, np.float64),
              "J": np.asarray(kin.jac, np.float64), "M": np.asarray(kin.mass, np.float64),
              "bias": np.asarray(kin.bias, np.float64), "q": np.asarray(kin.q, np.float64),
              "qd": np.asarray(kin.qd, np.float64), "limit": np.asarray(limit, np.float64)}
    cs = s0.ctrl._replace(q_posture=s0.ctrl.q_posture + 0.05)
    st = {"pos_r": np.asarray(cs.pos_r, np.float64), "quat_r": np.asarray(cs.quat_r, np.float64),
          "f_r": np.zeros(6), "q0": np.asarray(cs.q_posture, np.float64)}
    rng = np.random.default_rng(0)
    for _ in range(20):
        u = rng.normal(size=6).astype(np.float32)
        tau, cs = tick(cs, jnp.asarray(u))
        tau_np, st, v_np = _np_wave_impedance(params.gains, st, u.astype(np.float64), kin_np, loop)
        np.testing.assert_allclose(tau, tau_np, rtol=2e-3, atol=2e-3)
        np.testing.assert_allclose(cs.pos_r, st["pos_r"], atol=1e-5)
        np.testing.assert_allclose(cs.f_r, st["f_r"], rtol=1e-3, atol=1e-3)
        np.testing.assert_allclose(cs.v, v_np, rtol=1e-3, atol=1e-3)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="loop"):
        ControllerConfig(loop="fast")
    with pytest.raises(ValueError, match="b_v"):
        ControllerConfig(b_v=0.0)
    with pytest.raises(ValueError, match="damping"):
        ControllerConfig(damping=-1.0)


# --- kinematic singularities -----------------------------------------------------------------------

def _kin_with_jacobian(jac):
    """The point mass, moving, with Jacobian ``jac``."""
    q = jnp.array([0.01, -0.02, 0.03, 0.0, 0.01, 0.0, 0.2])
    qd = jnp.array([0.1, 0.0, -0.1, 0.05, 0.0, 0.02, -0.3])
    return Kinematics(pos=jnp.zeros(3), quat=jnp.array([1.0, 0, 0, 0]), twist=jac @ qd, jac=jac, mass=M_PM,
                      bias=jnp.zeros(7), q=q, qd=qd)


def _posture_gain(kin):
    """Largest gain of the nullspace map ``p -> N^T p`` in the kinetic metric ``|p|_{M^-1}``: at most 1 for
    an exact projector, and for a damped one."""
    lam, minv_jt = controllers.task_inertia(kin)
    n_t = np.eye(7) - np.asarray(kin.jac.T @ (minv_jt @ lam).T, np.float64)
    w = np.linalg.cholesky(np.linalg.inv(np.asarray(kin.mass, np.float64)))  # M^-1 = W W^T
    return np.linalg.norm(w.T @ n_t @ np.linalg.inv(w.T), 2)


def test_task_inertia_is_the_inverse_away_from_singularities():
    rng = np.random.default_rng(0)
    for _ in range(5):
        jac = rng.normal(size=(6, 7))
        a = rng.normal(size=(7, 7))
        mass = a @ a.T + 7 * np.eye(7)
        kin = _kin_with_jacobian(jnp.asarray(jac, jnp.float32))._replace(mass=jnp.asarray(mass, jnp.float32))
        lam, minv_jt = controllers.task_inertia(kin)
        np.testing.assert_allclose(lam, np.linalg.inv(jac @ np.linalg.solve(mass, jac.T)), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(minv_jt, np.linalg.solve(mass, jac.T), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("name", sorted(controllers.CONTROLLERS))
def test_torques_stay_finite_through_a_singularity(name):
    # The point mass with its first task row scaled by s: at s = 0 the Jacobian loses rank, as the arm's does
    # at its reach boundary. An undamped inverse of J M^-1 J^T gave NaN torques there (a clip keeps NaN).
    limit = jnp.full(7, 50.0)
    ctrl = jax.jit(functools.partial(controllers.CONTROLLERS[name], tau_limit=limit))
    command = jnp.array([1.0, -0.5, 0.3, 0.1, -0.2, 0.05])
    taus = {}
    for s in (1.0, 1e-3, 1e-7, 0.0):
        kin = _kin_with_jacobian(J_PM.at[0].multiply(s))
        cs = controllers.init_state(kin)._replace(pos_r=jnp.array([0.3, -0.1, 0.05]), q_posture=kin.q + 0.1)
        tau, cs = ctrl(GAINS, cs, command, kin)
        assert np.all(np.isfinite(tau)) and np.all(np.isfinite(cs.wrench)), (s, tau)
        assert _posture_gain(kin) <= 1.0 + 1e-5, s
        taus[s] = np.asarray(tau)
    if name != "wave_osc":  # the OSC wrench is Lambda times an error: large (but bounded) next to a singularity
        # no jump as the singularity is crossed: just short of it the torques are those at it
        np.testing.assert_allclose(taus[1e-7], taus[0.0], atol=1e-4)


#: a Panda configuration at the reach singularity (sigma_min(J) = 2e-5), met when a Wipe evaluation's runaway
#: reference stretched the arm; float32 jnp.linalg.inv of J M^-1 J^T is non-finite here (CPU).
Q_REACH_SINGULAR = [-0.13063108921051025, 1.2415738105773926, -0.11608699709177017, -0.4668973386287689,
                    0.005112374667078257, 2.1452598571777344, 2.038734197616577]


def test_panda_torques_finite_at_its_reach_singularity():
    import mujoco

    from wavejax import robot, tasks

    mj_model = tasks.mj_model("wipe")
    rb = robot.make_robot(mj_model)
    d = mujoco.MjData(mj_model)
    d.qpos[rb.arm_qpos] = Q_REACH_SINGULAR
    d.qvel[rb.arm_dof] = 0.05
    mujoco.mj_forward(mj_model, d)
    jacp, jacr = np.zeros((3, mj_model.nv)), np.zeros((3, mj_model.nv))
    mujoco.mj_jacSite(mj_model, d, jacp, jacr, rb.tcp_site)
    full = np.zeros((mj_model.nv, mj_model.nv))
    mujoco.mj_fullM(mj_model, d, full)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, d.site_xmat[rb.tcp_site])
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    jac = np.concatenate([jacp, jacr])[:, rb.arm_dof]
    assert np.linalg.svd(jac, compute_uv=False)[-1] < 1e-4  # the configuration is still the singular one
    kin = Kinematics(pos=f32(d.site_xpos[rb.tcp_site]), quat=f32(quat), twist=f32(jac @ d.qvel[rb.arm_dof]),
                     jac=f32(jac), mass=f32(full[np.ix_(rb.arm_dof, rb.arm_dof)]), bias=f32(d.qfrc_bias[rb.arm_dof]),
                     q=f32(d.qpos[rb.arm_qpos]), qd=f32(d.qvel[rb.arm_dof]))
    lam, _ = controllers.task_inertia(kin)
    assert np.all(np.isfinite(lam))
    assert _posture_gain(kin) <= 1.0 + 1e-3
    limit = jnp.asarray(rb.tau_limit, jnp.float32)
    # the reference 4.7 m away along +x, as in the episode (a 700 N spring force)
    cs = controllers.init_state(kin)._replace(pos_r=kin.pos + jnp.array([4.6, -0.75, 0.34]))
    for name, ctrl in controllers.CONTROLLERS.items():
        tau, _ = ctrl(GAINS, cs, jnp.array([1.0, -0.18, 0.08, 0.0, 0.1, -0.1]), kin, tau_limit=limit)
        assert np.all(np.isfinite(tau)), (name, tau)


@pytest.mark.parametrize("cond", [1.0, 1e3, 1e6, np.inf])
def test_damped_triangular_factors_the_damped_normal_matrix(cond):
    # R^T R = B^T B + delta^2 I, upper triangular, from well conditioned to rank deficient (cond = inf: one
    # singular value exactly zero), and R's inverse by back substitution
    rng = np.random.default_rng(int(min(cond, 1e9)))
    u, _ = np.linalg.qr(rng.normal(size=(7, 6)))
    v, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    s = np.geomspace(1.0, 1.0 / cond, 6) if np.isfinite(cond) else np.r_[np.geomspace(1.0, 0.1, 5), 0.0]
    b = (u * s) @ v.T
    delta = 1e-3
    r = np.asarray(controllers.damped_triangular(jnp.asarray(b, jnp.float32), jnp.float32(delta)), np.float64)
    assert np.all(np.tril(r, -1) == 0.0)
    np.testing.assert_allclose(r.T @ r, b.T @ b + delta**2 * np.eye(6), atol=2e-6)
    r_inv = np.asarray(controllers.triangular_inverse(jnp.asarray(r, jnp.float32)), np.float64)
    np.testing.assert_allclose(r_inv @ r, np.eye(6), atol=1e-6 * np.abs(r_inv).max() * np.abs(r).max())


def test_unrolled_cholesky_and_triangular_solves_match_float64():
    # task_inertia's own factorisation and substitutions, against NumPy in float64, for an SPD matrix of the
    # Panda's size and spread of scales (diagonal from 1e-2 to 3 kg m^2)
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(7, 7)))
    a = (q * np.geomspace(3.0, 1e-2, 7)) @ q.T
    b = rng.normal(size=(7, 6))
    low = np.asarray(controllers.cholesky(jnp.asarray(a, jnp.float32)), np.float64)
    assert np.all(np.triu(low, 1) == 0.0)
    np.testing.assert_allclose(low, np.linalg.cholesky(a), atol=2e-6)
    for t, lower in ((low, True), (low.T, False)):
        x = np.asarray(controllers.triangular_solve(jnp.asarray(t, jnp.float32), jnp.asarray(b, jnp.float32),
                                                    lower=lower), np.float64)
        np.testing.assert_allclose(x, np.linalg.solve(t, b), rtol=1e-4, atol=1e-4 * np.abs(x).max())
