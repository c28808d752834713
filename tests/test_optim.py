"""AdamW against a NumPy reference, and the cosine-with-warm-restarts schedule."""

import jax.numpy as jnp
import numpy as np

from wavejax import optim


def _np_adamw(params, grads_seq, lr, b1=0.9, b2=0.999, eps=1e-8, wd=0.01, clip=1.0):
    p = {k: v.astype(np.float64).copy() for k, v in params.items()}
    m = {k: np.zeros_like(v) for k, v in p.items()}
    v = {k: np.zeros_like(x) for k, x in p.items()}
    out = []
    for t, g in enumerate(grads_seq, start=1):
        norm = np.sqrt(sum(np.sum(x.astype(np.float64) ** 2) for x in g.values()))
        s = min(1.0, clip / max(norm, 1e-12))
        for k in p:
            gk = g[k] * s
            m[k] = b1 * m[k] + (1 - b1) * gk
            v[k] = b2 * v[k] + (1 - b2) * gk * gk
            mh, vh = m[k] / (1 - b1**t), v[k] / (1 - b2**t)
            p[k] = p[k] - lr * (mh / (np.sqrt(vh) + eps) + wd * p[k])
        out.append({k: x.copy() for k, x in p.items()})
    return out


def test_adamw_matches_numpy_reference():
    rng = np.random.default_rng(0)
    params = {"w": rng.normal(size=(3, 4)).astype(np.float32), "b": rng.normal(size=4).astype(np.float32)}
    grads = [{k: (rng.normal(size=v.shape) * (3.0 if i % 2 else 0.1)).astype(np.float32)
              for k, v in params.items()} for i in range(6)]
    ref = _np_adamw(params, grads, lr=1e-2)
    cfg = optim.AdamWConfig()
    p = {k: jnp.asarray(v) for k, v in params.items()}
    state = optim.init(p)
    for i, g in enumerate(grads):
        p, state, _ = optim.update(cfg, state, p, {k: jnp.asarray(v) for k, v in g.items()}, 1e-2)
        for k in p:
            np.testing.assert_allclose(p[k], ref[i][k], rtol=1e-5, atol=1e-6)
    assert int(state.step) == 6


def test_schedule_endpoints_and_restart():
    spe, period = 10, 100
    lr = lambda s: float(optim.cosine_warm_restarts(s, spe, 1e-4, 1e-5, period))
    np.testing.assert_allclose(lr(0), 1e-4, rtol=1e-6)
    np.testing.assert_allclose(lr(spe * period // 2), 5.5e-5, rtol=1e-5)
    assert abs(lr(spe * period - 1) - 1e-5) < 1e-8
    np.testing.assert_allclose(lr(spe * period), 1e-4, rtol=1e-6)      # warm restart
    np.testing.assert_allclose(lr(3 * spe * period + 7), lr(7), rtol=1e-6)
    values = [lr(s) for s in range(0, spe * period, 50)]
    assert all(a >= b for a, b in zip(values, values[1:]))
