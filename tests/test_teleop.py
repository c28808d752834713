"""The master side of wave teleoperation (wavejax.teleop): through the matched wave channel the slave
follows the master device's velocity in free space; one master tick reflects nothing and keeps the power
identity. (The scripted Lift operator is tested with its task in test_tasks.py, the collection and replay
of demonstrations in test_collect.py.)"""

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import teleop


def test_master_tracks_operator_velocity_in_free_space(lift_wa, lift_reset):
    # Through the matched channel the slave settles at the device velocity.
    p = lift_wa.default_params()
    s = lift_reset(p, jax.random.key(0))
    vel = jnp.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    source = teleop.master_source(teleop.MasterConfig().arrays(), p.gains.b, vel)
    adv = jax.jit(lambda s, ms: lift_wa.advance(p, s, -1.0, source, ms)[:2])
    ms = teleop.init_master()
    for _ in range(140):
        s, ms = adv(s, ms)
    x0 = s.obs["ee_pos"][0]
    for _ in range(20):
        s, ms = adv(s, ms)
    # Joint friction (about 1.3 N at the TCP) holds the slave behind while the springs wind up.
    assert 0.7 * 0.05 < float(s.obs["ee_pos"][0] - x0) < 1.05 * 0.05


def test_the_master_port_is_matched_and_keeps_the_power_identity():
    """One master tick from a moving state: the wave sent does not depend on the wave received (the exact
    port reflects none of it); the port obeys ``b xd_md = sqrt(2b) v_m + F_md``, with the spring force
    ``F_md = K_m (x_m - x_md) - b xd_md`` at the tick's port position, then moves by ``xd_md dt``; and the
    power into it is the waves' ``F_md xd_md = (u_m^2 - v_m^2) / 2``, per axis."""
    tick = jax.jit(teleop.master_tick)
    p, b = teleop.MasterConfig().arrays(), jnp.array([75.0, 75.0, 75.0, 5.0, 5.0, 5.0])
    rng = np.random.default_rng(0)
    s = teleop.MasterState(*(jnp.asarray(rng.normal(size=6) * 0.01, jnp.float32) for _ in range(6)))
    disp = jnp.asarray(rng.normal(size=6) * 1e-4, jnp.float32)
    v1, v2 = (jnp.asarray(rng.normal(size=6), jnp.float32) for _ in range(2))
    u1, s1 = tick(p, b, s, disp, v1)
    u2, s2 = tick(p, b, s, disp, v2)
    np.testing.assert_allclose(u1, u2, atol=1e-5)
    for v, u, st in ((v1, u1, s1), (v2, u2, s2)):
        f_md = p.stiffness * (st.x_m - s.x_md) - b * st.xd_md
        np.testing.assert_allclose(b * st.xd_md, jnp.sqrt(2 * b) * v + f_md, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(f_md * st.xd_md, (u * u - v * v) / 2, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(st.x_md, s.x_md + st.xd_md * teleop.DT, atol=1e-7)
    # the operator's displacement moves the device, less what the force it felt pushes back
    np.testing.assert_allclose(s1.x_m, s.x_m + disp - 0.5 * s.tau_m * teleop.DT**2 / p.mass, atol=1e-7)
