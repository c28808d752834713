"""AdamW with decoupled weight decay, bias correction and global-norm clipping; cosine warm restarts.

The step count lives in the optimiser state, so a checkpoint of the state resumes exactly.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class AdamWConfig:
    """Attributes: betas, eps, weight_decay (decoupled, multiplied by the learning rate), clip_norm
    (global gradient norm; 0 disables)."""

    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    weight_decay: float = 0.01
    clip_norm: float = 1.0


class AdamState(NamedTuple):
    step: jax.Array   # () int32 updates applied so far
    mu: dict          # first moments, like params
    nu: dict          # second moments, like params


def init(params) -> AdamState:
    zeros = jax.tree.map(jnp.zeros_like, params)
    return AdamState(step=jnp.int32(0), mu=zeros, nu=jax.tree.map(jnp.zeros_like, params))


def global_norm(tree) -> jax.Array:
    # each leaf reduced as a vector: XLA's CPU compiler took 18 s over the small test net's 29 leaves
    # reduced in their own shapes (0.5 s so), for the same sums
    return jnp.sqrt(sum(jnp.sum(jnp.square(x.reshape(-1))) for x in jax.tree.leaves(tree)))


@jax.named_scope("adamw")
def update(cfg: AdamWConfig, state: AdamState, params, grads, lr, weight_decay=None):
    """One AdamW step. ``lr`` and ``weight_decay`` may be traced (for vmapped scans).

    Returns:
      (new params, new state, gradient norm before clipping).
    """
    wd = cfg.weight_decay if weight_decay is None else weight_decay
    gnorm = global_norm(grads)
    if cfg.clip_norm > 0:
        scale = jnp.minimum(1.0, cfg.clip_norm / jnp.maximum(gnorm, 1e-12))
        grads = jax.tree.map(lambda g: g * scale, grads)
    step = state.step + 1
    mu = jax.tree.map(lambda m, g: cfg.b1 * m + (1 - cfg.b1) * g, state.mu, grads)
    nu = jax.tree.map(lambda v, g: cfg.b2 * v + (1 - cfg.b2) * g * g, state.nu, grads)
    c1 = 1 - cfg.b1 ** step.astype(jnp.float32)
    c2 = 1 - cfg.b2 ** step.astype(jnp.float32)
    new = jax.tree.map(
        lambda p, m, v: p - lr * ((m / c1) / (jnp.sqrt(v / c2) + cfg.eps) + wd * p), params, mu, nu)
    return new, AdamState(step=step, mu=mu, nu=nu), gnorm


def cosine_warm_restarts(step, steps_per_epoch: int, lr_max: float = 1e-4, lr_min: float = 1e-5,
                         period_epochs: int = 100):
    """SGDR: cosine from ``lr_max`` to ``lr_min`` over ``period_epochs`` epochs, then restart.

    ``step`` counts optimiser updates (traced or not); the schedule is continuous within an epoch.
    """
    period = steps_per_epoch * period_epochs
    frac = jnp.mod(jnp.asarray(step, jnp.float32), period) / period
    return lr_min + 0.5 * (lr_max - lr_min) * (1.0 + jnp.cos(math.pi * frac))
