"""Neural-network building blocks over plain dict params: dense, LayerNorm, GELU, dropout, and a causal
pre-LayerNorm transformer whose layers are stacked on a leading axis and run with an unrolled ``lax.scan``.

Without a band (the paper's), every position attends to every earlier one of its sequence, told apart by the
caller's absolute embeddings. With a band of width ``W`` (:func:`transformer_init`'s ``band``), position ``t``
attends to ``t - W + 1 .. t`` only, with a learned bias per head and offset and no absolute positions: an output
does not depend on where its sequence began, so a stream run one step at a time with each layer's keys and
values kept (:func:`transformer_step`) gives what the whole sequence gives.

Everything is written for one sequence (T, D); batch with ``vmap``.
"""

from __future__ import annotations

import functools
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


@jax.named_scope("layer_norm")
def layer_norm(p: dict, x, eps: float = 1e-5):
    """LayerNorm over the last axis, with a hand-written backward pass.

    Each pass reads a row once: the forward takes the mean and the mean square together, the backward its two
    row means, each one fused reduction, where differentiating ``jnp.var`` chains them (the variance waits for
    the mean; docs/performance.md#levers). The one-pass variance loses precision when a row's mean dwarfs its
    spread; the residual stream it normalises is not like that.
    """
    return _layer_norm(x, p["scale"], p["bias"], eps)


def _ln_stats(x, eps):
    mean = jnp.mean(x, -1, keepdims=True)
    var = jnp.maximum(jnp.mean(x * x, -1, keepdims=True) - mean * mean, 0.0)
    return mean, jax.lax.rsqrt(var + eps)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def _layer_norm(x, scale, bias, eps):
    return _layer_norm_fwd(x, scale, bias, eps)[0]


def _layer_norm_fwd(x, scale, bias, eps):
    mean, rstd = _ln_stats(x, eps)
    return (x - mean) * rstd * scale + bias, (x, mean, rstd, scale)


def _layer_norm_bwd(eps, res, g):
    x, mean, rstd, scale = res
    xhat = (x - mean) * rstd
    gx = g * scale
    # d/dx of xhat, applied to gx: rstd * (gx - mean(gx) - xhat * mean(gx * xhat)), both means in one pass
    dx = rstd * (gx - jnp.mean(gx, -1, keepdims=True) - xhat * jnp.mean(gx * xhat, -1, keepdims=True))
    lead = tuple(range(x.ndim - 1))
    return dx, jnp.sum(g * xhat, lead), jnp.sum(g, lead)


_layer_norm.defvjp(_layer_norm_fwd, _layer_norm_bwd)


def _mix32(x):
    """A bijective 32-bit integer hash with full avalanche (the "lowbias32" constants of C. Wellons'
    hash-prospector): every output bit depends on every input bit."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def keep_mask(key, shape, rate):
    """Bernoulli(1 - rate) keep decisions for dropout (to within 2^-24), one per element of ``shape``.

    Each element hashes its flat index with two words drawn from ``key``: two rounds of :func:`_mix32`, where
    ``jax.random.bernoulli`` runs a 20-round Threefry-2x32 block per two elements (on an H100 its draw was the
    largest fusion of a Wipe-size train step; docs/performance.md#train-step). Like Threefry's, the mask is a
    pure function of (key, index): the same under ``jit``, ``vmap`` and any device count, and independent
    between keys as far as the two words are.
    """
    n = math.prod(shape)
    if n > 2**32:
        raise ValueError(f"keep_mask: shape = {shape} has {n} elements; at most 2**32 per key")
    k = jax.random.bits(key, (2,), jnp.uint32)
    index = jax.lax.iota(jnp.uint32, n).reshape(shape)
    h = _mix32(_mix32(index ^ k[0]) + k[1])
    # the top 24 bits as a uniform on [0, 1), exactly representable in float32 (as jax.random.uniform)
    u = (h >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)
    return u >= rate


@jax.named_scope("dropout")
def dropout(key, x, rate, train: bool):
    """Inverted dropout (mask from :func:`keep_mask`); the identity when not training, or when ``rate``
    is a Python number equal to 0 (``rate`` may also be traced, for vmapped hyperparameter scans)."""
    if not train or (isinstance(rate, (int, float)) and rate == 0):
        return x
    return jnp.where(keep_mask(key, x.shape, rate), x / (1.0 - rate), 0.0)


def mlp_init(key, sizes: list[int]) -> dict:
    """An MLP as a dict of layers ``l0, l1, ...`` (sizes differ, so no stacking)."""
    keys = jax.random.split(key, len(sizes) - 1)
    return {f"l{i}": dense_init(k, a, b) for i, (k, a, b) in enumerate(zip(keys, sizes[:-1], sizes[1:]))}


def mlp(p: dict, x, act):
    """The layers of :func:`mlp_init` with ``act`` between them (none after the last)."""
    for i in range(len(p)):
        x = dense(p[f"l{i}"], x)
        if i < len(p) - 1:
            x = act(x)
    return x


def transformer_init(key, layers: int, heads: int, width: int, mlp_ratio: int = 4, band: int = 0) -> dict:
    """Stacked params of ``layers`` pre-LN blocks; every leaf has a leading (layers,) axis.

    ``band`` > 0 makes the attention banded (module docstring): each block gets ``rel_bias`` (heads, band),
    the logit bias of each head at offsets 0 .. band - 1, zero at init. ``width`` is a multiple of ``heads``
    (``policy.PolicyConfig`` checks it).
    """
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
        } | ({"rel_bias": jnp.zeros((heads, band))} if band > 0 else {})

    return jax.vmap(block)(jax.random.split(key, layers))


def band_width(p: dict) -> int:
    """The attention band of stacked block params ``p``; 0 if unbanded."""
    return p["rel_bias"].shape[-1] if "rel_bias" in p else 0


#: compute dtypes of the transformer's matmuls: inputs and weights are cast to it, products accumulate in float32.
#: A product that only feeds another matmul (q, k, v, the attention's output, the feed-forward's hidden layer and
#: its activation) stays in the compute dtype, as under PyTorch's autocast; the attention logits, whatever joins
#: the residual stream, the stream itself, LayerNorm and softmax are float32.
COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def compute_dtype(name: str):
    try:
        return COMPUTE_DTYPES[name]
    except KeyError:
        raise ValueError(f"compute_dtype = {name!r} is unknown; allowed: {sorted(COMPUTE_DTYPES)}") from None


def _matmul(spec: str, a, b, dtype, out=jnp.float32):
    """``einsum`` of ``a`` and ``b`` cast to ``dtype``, returned in ``out``."""
    return jnp.einsum(spec, a.astype(dtype), b.astype(dtype), preferred_element_type=out)


def _attention(bp: dict, h_q, kk, v, allowed, offset, dtype, drop):
    """One block's attention for queries at ``h_q`` (Tq, D) over keys ``kk`` and values ``v`` (S, H, hd).

    ``allowed`` (Tq, S) bool says who attends to whom, ``offset`` (Tq, S) int how far back each key is (it
    picks the block's ``rel_bias``; unused when unbanded), ``drop`` applies dropout to the attention weights.
    Returns what joins the residual stream, (Tq, D) float32.
    """
    with jax.named_scope("attention"):
        q = _matmul("td,dhk->thk", h_q, bp["wq"], dtype, dtype)                 # (Tq, H, hd)
        logits = _matmul("thk,shk->hts", q, kk, dtype) / math.sqrt(q.shape[-1])  # (H, Tq, S)
        if "rel_bias" in bp:
            logits = logits + bp["rel_bias"][:, offset]
        att = drop(jax.nn.softmax(jnp.where(allowed[None], logits, -1e30), axis=-1))
        # heads first, as the product's batch dimension leaves it: "thk" added a transpose that ran the product
        # about ten times slower on the CPU (docs/performance.md#policy-forward)
        o = _matmul("hts,shk->htk", att, v, dtype, dtype)
        return _matmul("htk,hkd->td", o, bp["wo"], dtype) + bp["bo"]


def _banded_attention(bp: dict, h, kk, v, mask, band: int, dtype, drop, key):
    """:func:`_attention` over a whole sequence (T, D) with a band of ``band``, computed block by block.

    The sequence is cut into blocks of ``band`` positions (zero-padded at the end); the queries of block i
    attend over the keys of blocks i - 1 and i, where everything the band allows them lies. ``drop(att,
    key)`` applies dropout, each block with its own key from ``key``. Returns (T, D) float32.
    """
    T, W = h.shape[0], band
    nb = -(-T // W)

    def blocks(a):                                                         # (T, ...) -> (nb, W, ...)
        a = jnp.pad(a, [(0, nb * W - T)] + [(0, 0)] * (a.ndim - 1))
        return a.reshape((nb, W) + a.shape[1:])

    def with_previous(b):                                                  # (nb, W, ...) -> (nb, 2W, ...)
        return jnp.concatenate([jnp.concatenate([jnp.zeros_like(b[:1]), b[:-1]]), b], axis=1)

    offset = W + jnp.arange(W)[:, None] - jnp.arange(2 * W)[None, :]       # (W, 2W): how far back
    key_mask = with_previous(blocks(mask))                                 # (nb, 2W)
    allowed = ((offset >= 0) & (offset < W))[None] & key_mask[:, None, :] | (offset == 0)[None]
    offset = jnp.clip(offset, 0, W - 1)
    o = jax.vmap(lambda hq, kb, vb, al, kd: _attention(bp, hq, kb, vb, al, offset, dtype, lambda a: drop(a, kd)))(
        blocks(h), with_previous(blocks(kk)), with_previous(blocks(v)), allowed, jax.random.split(key, nb))
    return o.reshape(nb * W, -1)[:T]


def _keys_values(bp: dict, h, dtype):
    """One block's keys and values (T, H, hd) at the normalised inputs ``h`` (T, D), in ``dtype``."""
    # Three projections (these two and the query in _attention), not one fused: on an H100 the fused one's
    # output split and gradient concatenation moved q/k/v-sized arrays between layouts (docs/performance.md#train-step).
    with jax.named_scope("attention"):
        return (_matmul("td,dhk->thk", h, bp["wk"], dtype, dtype),
                _matmul("td,dhk->thk", h, bp["wv"], dtype, dtype))


def _feed_forward(bp: dict, x, act, dtype):
    with jax.named_scope("mlp"):
        h = _matmul("td,df->tf", layer_norm(bp["ln2"], x), bp["fc1"]["w"], dtype, dtype)
        h = act(h + bp["fc1"]["b"].astype(dtype))
        return _matmul("tf,fd->td", h, bp["fc2"]["w"], dtype) + bp["fc2"]["b"]


def transformer(p: dict, x, mask, *, act, rate, key, train: bool, dtype=jnp.float32, last_only: bool = False):
    """Causal transformer over one sequence.

    Args:
      p: stacked block params from :func:`transformer_init`.
      x: (T, D) embeddings.
      mask: (T,) bool, positions that hold data; others are neither attended to nor trusted.
      act: activation of the feed-forward layer.
      rate, key, train: the dropout rate, its PRNG key (ignored when not training) and whether dropout is on.
      dtype: compute dtype of the matmuls (see :data:`COMPUTE_DTYPES`).
      last_only: compute the last block for the last position alone, and return (1, D), as acting needs (one
        action, from the newest step): it saves about 1/layers of the forward (the earlier blocks and the last
        one's keys and values still run over every position). Not for training: the dropout masks would
        differ from the full forward's.

    Returns:
      (T, D) outputs, or (1, D) with ``last_only``; output t depends only on inputs at positions <= t (and,
      banded, > t - band).
    """
    if last_only and train:
        raise ValueError("transformer: last_only = True is for inference; it needs train = False")
    T = x.shape[0]
    band = band_width(p)
    # A band much narrower than the sequence (a whole demonstration, for training) attends block by block
    # (_banded_attention), 2 band keys a query instead of T: the dense band's result, to rounding (tested).
    blocked = band and T > 2 * band
    if not blocked or last_only:  # the dense (T, T) layout, for all rows or for the last block's last one
        offset = jnp.arange(T)[:, None] - jnp.arange(T)[None, :]               # (T, T): how far back
        allowed = (offset >= 0) & mask[None, :] & ((offset < band) if band else True)
        # A row with nothing to attend to (a padded position) attends to itself, so softmax stays finite.
        allowed = allowed | (offset == 0)
        offset = jnp.clip(offset, 0, max(band - 1, 0))
    layers = jax.tree.leaves(p)[0].shape[0]
    keys = jax.random.split(key, layers)

    def block(x, args, rows=slice(None)):
        """One block; its output is at positions ``rows`` (every position, or the last one)."""
        bp, k = args
        k1, k2, k3 = jax.random.split(k, 3)
        h = layer_norm(bp["ln1"], x)                                       # (T, D)
        kk, v = _keys_values(bp, h, dtype)
        if blocked and rows == slice(None):
            o = _banded_attention(bp, h, kk, v, mask, band, dtype, lambda a, kd: dropout(kd, a, rate, train), k1)
        else:
            o = _attention(bp, h[rows], kk, v, allowed[rows], offset[rows], dtype,
                           lambda a: dropout(k1, a, rate, train))
        x = x[rows] + dropout(k2, o, rate, train)
        x = x + dropout(k3, _feed_forward(bp, x, act, dtype), rate, train)
        return x, None

    # Unrolled: a rolled scan stacks every layer's saved activations into (layers, ...) buffers and slices them
    # back out backward, copies that took a fifth of a Wipe-size H100 train step (docs/performance.md#levers).
    if not last_only:
        x, _ = jax.lax.scan(block, x, (p, keys), unroll=True)
        return x
    if layers > 1:
        x, _ = jax.lax.scan(block, x, jax.tree.map(lambda a: a[:-1], (p, keys)), unroll=True)
    return block(x, jax.tree.map(lambda a: a[-1], (p, keys)), rows=slice(T - 1, T))[0]


def stream_init(layers: int, band: int, heads: int, head_dim: int, dtype=jnp.float32) -> dict:
    """The empty cache of a banded transformer, for :func:`transformer_step`.

    ``k``, ``v`` (layers, band, heads, head_dim) in the compute ``dtype`` hold each block's keys and values of
    the last ``band`` steps in a ring (step ``t`` in slot ``t % band``); ``time`` (band,) int32 the step each
    slot holds, -1 while empty; ``t`` the next step's index. ``band`` >= 1: a stream needs a banded transformer.
    """
    zeros = jnp.zeros((layers, band, heads, head_dim), dtype)
    return {"k": zeros, "v": zeros, "time": jnp.full((band,), -1, jnp.int32), "t": jnp.int32(0)}


def transformer_step(p: dict, x, cache: dict, *, act, dtype=jnp.float32):
    """A banded transformer's output at the next step of a stream, and the cache with that step in it.

    :func:`transformer`'s last output over the whole stream so far (all positions real) at the cost of one
    position: each block attends from the new step over the cached last ``band`` steps. Inference only (no dropout).

    Args:
      p: stacked, banded block params.
      x: (D,) the new step's embedding.
      cache: from :func:`stream_init` or the previous call.
      act, dtype: as :func:`transformer`'s.

    Returns:
      ((D,) output, cache).
    """
    band = band_width(p)
    if cache["k"].shape[1] != band:
        raise ValueError(f"transformer_step: the cache holds {cache['k'].shape[1]} steps, the band is {band}")
    t = cache["t"]
    slot = t % band
    time = cache["time"].at[slot].set(t)
    allowed = (time >= 0)[None]                                            # (1, band)
    offset = jnp.clip(t - time, 0, band - 1)[None]

    K, V = cache["k"], cache["v"]
    x = x[None]                                                            # (1, D)
    # A Python loop over the layers, each writing its key and value into the whole cache in place: a scan would
    # slice the cache into per-layer inputs and stack them back, under vmap moving the whole cache's batch axis
    # twice a step, twice as slow (docs/performance.md#stream-attention).
    for layer in range(K.shape[0]):
        bp = jax.tree.map(lambda a: a[layer], p)
        h = layer_norm(bp["ln1"], x)
        kk, v = _keys_values(bp, h, dtype)
        K = K.at[layer, slot].set(kk[0].astype(K.dtype))
        V = V.at[layer, slot].set(v[0].astype(V.dtype))
        x = x + _attention(bp, h, K[layer], V[layer], allowed, offset, dtype, lambda a: a)
        x = x + _feed_forward(bp, x, act, dtype)
    return x[0], {"k": K, "v": V, "time": time, "t": t + 1}
