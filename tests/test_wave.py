import numpy as np
import jax.numpy as jnp

from wavejax import wave


def test_round_trip_and_power_identity():
    rng = np.random.default_rng(0)
    xd, f = rng.normal(size=(2, 100, 6)).astype(np.float32)
    b = wave.port_impedance(75.0, 7.5)
    u, v = wave.to_waves(xd, f, b)
    xd2, f2 = wave.from_waves(u, v, b)
    np.testing.assert_allclose(xd2, xd, atol=1e-5)
    np.testing.assert_allclose(f2, f, atol=1e-4)
    np.testing.assert_allclose(wave.power(u, v), np.sum(f * xd, -1), rtol=1e-4, atol=1e-4)


def test_closed_form_values():
    # b = 2: u = (2 xd + f)/2, v = (2 xd - f)/2.
    u, v = wave.to_waves(jnp.array([1.0]), jnp.array([2.0]), 2.0)
    np.testing.assert_allclose([u[0], v[0]], [2.0, 0.0])
    # A port terminated by a damper equal to b reflects nothing: f = b xd -> v = 0.
    u, v = wave.to_waves(jnp.array([0.3]), 75.0 * jnp.array([0.3]), 75.0)
    np.testing.assert_allclose(v, 0.0, atol=1e-6)


def test_port_impedance_layout():
    b = wave.port_impedance(jnp.array([1.0, 2.0]), 3.0)
    np.testing.assert_array_equal(b, [[1, 1, 1, 3, 3, 3], [2, 2, 2, 3, 3, 3]])
