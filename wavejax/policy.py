"""The policy: observation -> MLP encoder -> causal transformer -> MLP head -> action (docs/spec.md §6).

Params are a plain dict, with the normalisation statistics (not trained); written for one sequence, vmap at
the call site::

    {"encoder": mlp, "pos": (context, D), "transformer": stacked blocks, "ln_f": ..., "head": mlp,
     "norm": {"obs_mean", "obs_std", "act_mean", "act_std", "act_base"}}

Two attentions (``PolicyConfig.attention``), each with its rollout :class:`Memory` (:func:`memory`):

- ``"window"``, the paper's: acting, the transformer runs over a rolling window of the last ``context``
  observations, with learned absolute positions ("pos"), at every policy step.
- ``"stream"``, beyond the paper: each position attends to the last ``context`` steps (itself included) with
  a learned bias per offset, so a rollout keeps every layer's keys and values and runs the transformer on the
  new step alone (``nn.transformer_step``), about 1/context of the window's work. Deeper layers then see
  further back than ``context``, and it trains on whole episodes (``train``), not windows; its action at every
  step is the one its sequence forward gives over the episode so far.

The network predicts ``action = obs @ act_base + act_mean + act_std * output``. With ``PolicyConfig.residual``
(the default) ``act_base`` picks the previous action out of the observation, so the network predicts the
motion channel's change from one policy step to the next (otherwise ``act_base`` is zero): the channel
low-passes the operator, and predicted outright, the network's error (about 0.14 of the labels' spread at the
CPU size) was as large as that change, and the cloned policy repeated itself (docs/spec.md §6.2).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from typing import Callable, NamedTuple

from wavejax import architectures, nn

ROBOT_OBS = ("ee_pos", "ee_quat")
MAX_CONTEXT = 60
ATTENTIONS = ("window", "stream")


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Architecture of the policy network (sizes are static: they fix the shapes).

    Attributes:
      arch: control architecture name; fixes the label and the action observations.
      obs_keys: observation keys, in the order they are concatenated.
      action_dim: 7 with a gripper channel, 6 without.
      layers, heads, embed: transformer depth, heads and width.
      context: steps of history the transformer sees (at most 60, i.e. 3 s at 20 Hz).
      hidden: width of the encoder and head MLPs' hidden layer.
      dropout: dropout rate inside the transformer.
      activation: name of the activation function.
      residual: predict the motion channel as a change from the previous action the policy observes
        (see the module docstring); the gripper channel is always predicted outright.
      compute_dtype: dtype of the transformer's matmuls (``nn.COMPUTE_DTYPES``).
      attention: ``"window"`` (the paper's) or ``"stream"`` (see the module docstring).
    """

    arch: str = "WA"
    obs_keys: tuple = ()
    action_dim: int = 7
    layers: int = 4
    heads: int = 8
    embed: int = 256
    context: int = 60
    hidden: int = 256
    dropout: float = 0.1
    activation: str = "gelu"
    residual: bool = True
    compute_dtype: str = "float32"
    attention: str = "window"

    def __post_init__(self):
        if self.attention not in ATTENTIONS:
            raise ValueError(f"PolicyConfig.attention = {self.attention!r}; allowed: {ATTENTIONS}")
        architectures.get(self.arch)
        nn.activation(self.activation)
        nn.compute_dtype(self.compute_dtype)
        if not 1 <= self.context <= MAX_CONTEXT:
            raise ValueError(f"PolicyConfig.context = {self.context}; allowed 1..{MAX_CONTEXT}")
        for name in ("layers", "heads", "embed", "hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"PolicyConfig.{name} = {getattr(self, name)}; must be >= 1")
        if self.embed % self.heads:
            raise ValueError(f"PolicyConfig.embed = {self.embed} must be a multiple of heads = {self.heads}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"PolicyConfig.dropout = {self.dropout}; allowed [0, 1)")
        if self.action_dim not in (6, 7):
            raise ValueError(f"PolicyConfig.action_dim = {self.action_dim}; allowed 6 or 7")


def obs_keys_for(task, arch: str, observe_force: bool = False, observe_gripper: bool = False) -> tuple:
    """What a policy of ``arch`` observes on ``task`` (docs/spec.md §6.1): robot pose, task state, previous
    action (and reaction); for the ablations, the interaction force and the finger positions (why the fingers
    are left out by default, as in the paper: docs/design.md#what-the-lift-quickstart-taught)."""
    a = architectures.get(arch)
    sample = jax.eval_shape(task.reset, task.default_params(), jax.random.key(0)).obs
    gripper = ("gripper_qpos",) if observe_gripper and "gripper_qpos" in sample else ()
    common = set(ROBOT_OBS) | {"gripper_qpos", "prev_u", "prev_v", "prev_xd_r", "force"}
    task_keys = tuple(sorted(k for k in sample if k not in common))
    return ROBOT_OBS + gripper + task_keys + a.action_obs + (("force",) if observe_force else ())


def flatten_obs(obs: dict, keys: tuple):
    """Concatenate the chosen observation entries on the last axis."""
    return jnp.concatenate([jnp.asarray(obs[k]) for k in keys], axis=-1)


def init(config: PolicyConfig, key, obs_dim: int, norm: dict | None = None) -> dict:
    """Fresh params; ``norm`` holds training-set statistics (identity if None)."""
    ke, kp, kt, kh = jax.random.split(key, 4)
    D = config.embed
    stream = config.attention == "stream"
    params = {
        "encoder": nn.mlp_init(ke, [obs_dim, config.hidden, D]),
        "transformer": nn.transformer_init(kt, config.layers, config.heads, D, band=config.context if stream else 0),
        "ln_f": nn.layer_norm_init(D),
        "head": nn.mlp_init(kh, [D, config.hidden, config.action_dim]),
        "norm": norm or identity_norm(obs_dim, config.action_dim),
    }
    if not stream:
        params["pos"] = jax.random.normal(kp, (config.context, D)) * 0.02
    return params


def identity_norm(obs_dim: int, action_dim: int) -> dict:
    return {"obs_mean": jnp.zeros(obs_dim), "obs_std": jnp.ones(obs_dim),
            "act_mean": jnp.zeros(action_dim), "act_std": jnp.ones(action_dim),
            "act_base": jnp.zeros((obs_dim, action_dim))}


def action_base(config: PolicyConfig, sizes: dict) -> np.ndarray:
    """The (obs_dim, action_dim) matrix that maps a raw observation to the action the network's output is
    added to: the previous action (the architecture's first action observation) on the motion channel with
    ``config.residual``, zero otherwise. ``sizes``: the width of each of ``config.obs_keys``."""
    widths = [int(sizes[k]) for k in config.obs_keys]
    base = np.zeros((sum(widths), config.action_dim), np.float32)
    if config.residual:
        key = architectures.get(config.arch).action_obs[0]
        if key not in config.obs_keys:
            raise ValueError(f"PolicyConfig.residual = True needs the previous action {key!r} among obs_keys "
                             f"{config.obs_keys}")
        at = sum(widths[:config.obs_keys.index(key)])
        base[at:at + 6, :6] = np.eye(6, dtype=np.float32)
    return base


def fit_norm(obs: np.ndarray, actions: np.ndarray, base: np.ndarray, eps: float = 1e-3) -> dict:
    """Normalisation statistics from (N, obs_dim) observations and (N, action_dim) labels; the action
    statistics are those of what the network predicts, ``actions - obs @ base`` (:func:`action_base`)."""
    target = actions - obs @ base
    return {"obs_mean": jnp.asarray(obs.mean(0), jnp.float32),
            "obs_std": jnp.asarray(np.maximum(obs.std(0), eps), jnp.float32),
            "act_mean": jnp.asarray(target.mean(0), jnp.float32),
            "act_std": jnp.asarray(np.maximum(target.std(0), eps), jnp.float32),
            "act_base": jnp.asarray(base, jnp.float32)}


def apply(config: PolicyConfig, params: dict, obs_TxO, mask_T, key=None, train: bool = False, dropout=None,
          last_only: bool = False):
    """Normalised actions (T, action_dim) for one sequence of raw observations.

    Args:
      obs_TxO: (T, obs_dim) raw observations, oldest first: T <= context for the window attention; for the
        stream attention any T, and the episode from its start (real steps first, padding after them) for
        the outputs to be what a rollout's :class:`Memory` gives.
      mask_T: (T,) bool, which positions hold real steps (False before an episode's start).
      key: dropout key (needed when ``train``).
      dropout: the dropout rate, overriding ``config.dropout`` (may be traced, for vmapped scans).
      last_only: the action at the last position alone, (1, action_dim), computed without the last block's
        work at the other positions (``nn.transformer``); inference only.
    """
    act = nn.activation(config.activation)
    h = _encode(params, obs_TxO, act)
    if "pos" in params:
        h = h + params["pos"][:obs_TxO.shape[0]]
    key = jax.random.key(0) if key is None else key
    h = nn.transformer(params["transformer"], h, mask_T, act=act, rate=config.dropout if dropout is None else dropout,
                       key=key, train=train, dtype=nn.compute_dtype(config.compute_dtype), last_only=last_only)
    return _head(params, h, act)


def _encode(params: dict, obs, act):
    """The encoder's embeddings (..., D) of raw observations (..., obs_dim), normalised first."""
    n = params["norm"]
    with jax.named_scope("encoder"):
        return nn.mlp(params["encoder"], (obs - n["obs_mean"]) / n["obs_std"], act)


def _head(params: dict, h, act):
    """The head's normalised actions (..., action_dim) from the transformer's outputs (..., D)."""
    with jax.named_scope("head"):
        return nn.mlp(params["head"], nn.layer_norm(params["ln_f"], h), act)


def denormalize(params: dict, act_norm, obs):
    """Actions from the network's outputs ``act_norm`` (..., action_dim) and the raw observations ``obs``
    (..., obs_dim) they were computed at."""
    n = params["norm"]
    return act_norm * n["act_std"] + n["act_mean"] + obs @ n["act_base"]


def normalize_actions(params: dict, act, obs):
    """The network's target for actions ``act`` at raw observations ``obs``: the inverse of :func:`denormalize`."""
    n = params["norm"]
    return (act - obs @ n["act_base"] - n["act_mean"]) / n["act_std"]


def act(config: PolicyConfig, params: dict, obs_TxO, mask_T):
    """The action to take now: the de-normalised output at the last position of the window."""
    return denormalize(params, apply(config, params, obs_TxO, mask_T, last_only=True)[-1], obs_TxO[-1])


class Memory(NamedTuple):
    """What an actor remembers between policy steps, for one environment: ``init(obs_dim) -> state`` at an
    episode's start; ``step(params, state, obs (obs_dim,)) -> (action, state)`` acts on the new flat
    observation (:func:`flatten_obs`)."""

    init: Callable
    step: Callable


def window_memory(context: int, act_fn: Callable) -> Memory:
    """A rolling window of the last ``context`` observations (oldest first, steps before the episode's start
    masked out: the training windows' layout), acted on by ``act_fn(params, window (T, O), mask (T,)) -> action``."""

    def init(obs_dim):
        return jnp.zeros((context, obs_dim), jnp.float32), jnp.zeros((context,), bool)

    def step(params, state, obs):
        buf, mask = state  # the new observation (O,) in, the oldest out
        buf, mask = jnp.concatenate([buf[1:], obs[None]]), jnp.concatenate([mask[1:], jnp.ones((1,), bool)])
        return act_fn(params, buf, mask), (buf, mask)

    return Memory(init, step)


def stream_memory(config: PolicyConfig) -> Memory:
    """Every layer's keys and values of the last ``config.context`` steps (``nn.stream_init``), for the
    stream attention: each step runs the network on the new observation alone."""
    if config.attention != "stream":
        raise ValueError(f"stream_memory: PolicyConfig.attention = {config.attention!r}; it needs 'stream'")
    act_fn, dtype = nn.activation(config.activation), nn.compute_dtype(config.compute_dtype)

    def init(obs_dim):
        del obs_dim
        return nn.stream_init(config.layers, config.context, config.heads, config.embed // config.heads, dtype)

    def step(params, cache, obs):
        h, cache = nn.transformer_step(params["transformer"], _encode(params, obs, act_fn), cache, act=act_fn,
                                       dtype=dtype)
        return denormalize(params, _head(params, h, act_fn), obs), cache

    return Memory(init, step)


def memory(config: PolicyConfig) -> Memory:
    """How a rollout runs a policy of ``config``: on its window, or on its stream's cache."""
    if config.attention == "stream":
        return stream_memory(config)
    return window_memory(config.context, lambda params, buf, mask: act(config, params, buf, mask))
