"""The transformer's parts (wavejax.nn): layer norm and its hand-written backward, dropout masks."""

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import nn


def test_layer_norm_and_its_hand_written_backward_match_the_textbook_form():
    """nn.layer_norm (one-pass statistics, custom VJP) against mean/var LayerNorm differentiated by JAX,
    on rows with an offset (the one-pass variance's weak spot) and under vmap."""
    x = jax.random.normal(jax.random.key(3), (4, 6, 24)) * 2.0 + 3.0
    p = {"scale": jax.random.normal(jax.random.key(4), (24,)), "bias": jax.random.normal(jax.random.key(5), (24,))}

    def textbook(p, x, eps=1e-5):
        m, v = jnp.mean(x, -1, keepdims=True), jnp.var(x, -1, keepdims=True)
        return (x - m) / jnp.sqrt(v + eps) * p["scale"] + p["bias"]

    np.testing.assert_allclose(nn.layer_norm(p, x), textbook(p, x), atol=2e-5)
    y = nn.layer_norm(p, x)
    xhat = (y - p["bias"]) / p["scale"]                                       # before the affine part:
    np.testing.assert_allclose(jnp.mean(xhat, -1), 0.0, atol=1e-4)            # zero mean, unit variance
    np.testing.assert_allclose(jnp.var(xhat, -1), 1.0, rtol=1e-3)
    loss = lambda f: (lambda p, x: jnp.sum(jnp.sin(jax.vmap(lambda r: f(p, r))(x))))
    got, want = jax.grad(loss(nn.layer_norm), (0, 1))(p, x), jax.grad(loss(textbook), (0, 1))(p, x)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-5)


def test_dropout_mask_keeps_the_right_fraction_independently_and_is_a_function_of_key_and_index():
    """The hashed keep mask: its keep rate is within 4 sd of 1 - rate, neighbouring elements and
    the same element under two keys are uncorrelated (their joint keep rate is the product), it is the
    same under vmap as one key at a time, and a rate of 0 keeps everything."""
    rate, shape = 0.1, (64, 12, 60)
    n = np.prod(shape)
    keys = jax.random.split(jax.random.key(0), 8)
    masks = np.asarray(jax.jit(jax.vmap(lambda k: nn.keep_mask(k, shape, rate)))(keys)).reshape(8, -1)
    sd = np.sqrt(rate * (1 - rate) / masks.size)
    assert abs(masks.mean() - (1 - rate)) < 4 * sd
    for a, b in ((masks[:, 1:], masks[:, :-1]), (masks[1:], masks[:-1])):  # neighbours; other keys
        joint = (a & b).mean()
        assert abs(joint - (1 - rate) ** 2) < 4 * np.sqrt((1 - rate) ** 2 * (1 - (1 - rate) ** 2) / a.size)
    one = np.asarray(nn.keep_mask(keys[3], shape, rate)).reshape(-1)
    np.testing.assert_array_equal(one, masks[3])
    assert np.asarray(nn.keep_mask(keys[0], (n,), 0.0)).all()
    x = jnp.ones(shape)
    assert nn.dropout(keys[0], x, 0.0, True) is x  # a static rate of 0 adds nothing to the program


# --- the stream attention (a variant beyond the paper): banded, relative, run step by step ---------------
