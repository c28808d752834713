"""Neural-network building blocks over plain dict params: dense, LayerNorm, GELU, dropout, and a causal
pre-LayerNorm transformer whose layers are stacked on a leading axis and run with ``lax.scan``.

Everything is written for one sequence (T, D); batch with ``vmap``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

ACTIVATIONS = {"gelu": jax.nn.gelu, "relu": jax.nn.relu, "tanh": jnp.tanh}


def activation(name: str):
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"activation = {name!r} is unknown; allowed: {sorted(ACTIVATIONS)}") from None


def dense_init(key, d_in: int, d_out: int, scale: float = 1.0) -> dict:
    """A dense layer with a variance-preserving normal init, ``scale / sqrt(d_in)``."""
    return {"w": jax.random.normal(key, (d_in, d_out)) * (scale / math.sqrt(d_in)), "b": jnp.zeros(d_out)}


def dense(p: dict, x):
    return x @ p["w"] + p["b"]


def layer_norm_init(d: int) -> dict:
    return {"scale": jnp.ones(d), "bias": jnp.zeros(d)}


def layer_norm(p: dict, x, eps: float = 1e-5):
    mean = jnp.mean(x, -1, keepdims=True)
    var = jnp.var(x, -1, keepdims=True)
    return (x - mean) * jax.lax.rsqrt(var + eps) * p["scale"] + p["bias"]


def dropout(key, x, rate: float, train: bool):
    """Inverted dropout; identity when not training, or rate is 0 (``rate`` may be traced)."""
    if not train:
        return x
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), 0.0)


def mlp_init(key, sizes: list[int]) -> dict:
    """An MLP as a dict of layers ``l0, l1, ...`` (sizes differ, so no stacking)."""
    keys = jax.random.split(key, len(sizes) - 1)
    return {f"l{i}": dense_init(k, a, b) for i, (k, a, b) in enumerate(zip(keys, sizes[:-1], sizes[1:]))}


def mlp(p: dict, x, act, final_act: bool = False):
    n = len(p)
    for i in range(n):
        x = dense(p[f"l{i}"], x)
        if i < n - 1 or final_act:
            x = act(x)
    return x


def transformer_init(key, layers: int, heads: int, width: int, mlp_ratio: int = 4) -> dict:
    """Stacked params of ``layers`` pre-LN blocks; every leaf has a leading (layers,) axis."""
    if width % heads:
        raise ValueError(f"embed = {width} must be a multiple of heads = {heads}")
    hd = width // heads

    def block(k):
        kq, kk, kv, ko, k1, k2 = jax.random.split(k, 6)
        n = lambda k, shape, fan_in, s=1.0: jax.random.normal(k, shape) * (s / math.sqrt(fan_in))
        out_scale = 1.0 / math.sqrt(2 * layers)  # keep the residual stream's variance bounded with depth
        return {
            "ln1": layer_norm_init(width), "ln2": layer_norm_init(width),
            "wq": n(kq, (width, heads, hd), width), "wk": n(kk, (width, heads, hd), width),
            "wv": n(kv, (width, heads, hd), width), "wo": n(ko, (heads, hd, width), width, out_scale),
            "bo": jnp.zeros(width),
            "fc1": dense_init(k1, width, mlp_ratio * width),
            "fc2": dense_init(k2, mlp_ratio * width, width, out_scale),
        }

    return jax.vmap(block)(jax.random.split(key, layers))


def transformer(p: dict, x, mask, *, act, rate, key, train: bool):
    """Causal transformer over one sequence.

    Args:
      p: stacked block params from :func:`transformer_init`.
      x: (T, D) embeddings.
      mask: (T,) bool, positions that hold data; others are neither attended to nor trusted.
      act: activation of the feed-forward layer.
      rate: dropout rate.
      key: PRNG key for dropout (ignored when not training).
      train: whether dropout is on.

    Returns:
      (T, D) outputs; output t depends only on inputs at positions <= t.
    """
    T = x.shape[0]
    allowed = jnp.tril(jnp.ones((T, T), bool)) & mask[None, :]
    # A row with nothing to attend to (a padded position) attends to itself, so softmax stays finite.
    allowed = allowed | jnp.eye(T, dtype=bool)
    layers = jax.tree.leaves(p)[0].shape[0]
    keys = jax.random.split(key, layers)

    def block(x, args):
        bp, k = args
        k1, k2, k3 = jax.random.split(k, 3)
        h = layer_norm(bp["ln1"], x)                                       # (T, D)
        q = jnp.einsum("td,dhk->thk", h, bp["wq"])                          # (T, H, hd)
        kk = jnp.einsum("td,dhk->thk", h, bp["wk"])
        v = jnp.einsum("td,dhk->thk", h, bp["wv"])
        logits = jnp.einsum("thk,shk->hts", q, kk) / math.sqrt(q.shape[-1])  # (H, T, T)
        logits = jnp.where(allowed[None], logits, -1e30)
        att = dropout(k1, jax.nn.softmax(logits, axis=-1), rate, train)
        o = jnp.einsum("hts,shk->thk", att, v)
        x = x + dropout(k2, jnp.einsum("thk,hkd->td", o, bp["wo"]) + bp["bo"], rate, train)
        h = act(dense(bp["fc1"], layer_norm(bp["ln2"], x)))
        x = x + dropout(k3, dense(bp["fc2"], h), rate, train)
        return x, None

    x, _ = jax.lax.scan(block, x, (p, keys))
    return x
