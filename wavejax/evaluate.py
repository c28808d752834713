"""The paper's evaluation protocol (docs/spec.md §7): 10 seeds, each fixing a set of 50 environments, all rolled
out in one jitted, vmapped (chunked) computation. A NaN episode is counted apart: neither success nor failure.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import rollout

EVAL_ROOT = 20260612  # environments of the protocol: key(EVAL_ROOT) -> seed -> environment


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """The protocol: ``seeds`` x ``envs`` rollouts, run ``chunk`` at a time (the backend's default if None:
    ``rollout.default_chunk``), each episode up to ``horizon`` policy steps (the task's if None)."""

    seeds: int = 10
    envs: int = 50
    chunk: int | None = None
    horizon: int | None = None

    def __post_init__(self):
        for name in ("seeds", "envs", "chunk", "horizon"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, (int, np.integer)) or value < 1):
                raise ValueError(f"EvalConfig.{name} = {value!r}; must be an integer >= 1")

    @property
    def rollouts(self) -> int:
        return self.seeds * self.envs


def env_keys(seeds: int, envs: int):
    """(seeds * envs,) keys: environment e of seed s is ``fold_in(fold_in(key(EVAL_ROOT), s), e)``."""
    root = jax.random.key(EVAL_ROOT)
    per_seed = lambda s: jax.vmap(lambda e: jax.random.fold_in(jax.random.fold_in(root, s), e))(jnp.arange(envs))
    return jax.vmap(per_seed)(jnp.arange(seeds)).reshape(-1)


def make_eval_fn(task, params, policy_config, chunk: int, horizon: int | None = None, progress=None):
    """Jitted ``(keys, policy params) -> (success, nan, steps, reward)`` over a batch of environments; ``reward``
    is the task's final progress (Wipe: the proportion of blobs wiped), which says more than all-or-nothing
    success. ``progress``: see ``rollout.run_until_done_batch``."""
    actor = rollout.policy_actor(task, params, policy_config)

    def run(keys, sims, pparams):
        ts = rollout.run_until_done_batch(task, lambda _: (params, actor, pparams), keys, horizon=horizon, sims=sims,
                                          progress=progress)
        return ts.success, ts.nan, ts.t, ts.reward

    return jax.jit(lambda keys, pparams: rollout.batched(lambda k, sims: run(k, sims, pparams), keys, chunk,
                                                         per_chunk=True, backend=task.backend))


def summarize(success: np.ndarray, nan: np.ndarray, seeds: int, envs: int, reward: np.ndarray | None = None) -> dict:
    per_seed = success.reshape(seeds, envs).mean(1)
    extra = {} if reward is None else {"mean_reward": float(np.nanmean(np.where(nan, np.nan, reward)))
                                       if not nan.all() else float("nan")}
    return extra | {
        "mean": float(per_seed.mean()),
        "sd": float(per_seed.std(ddof=1)) if seeds > 1 else float("nan"),
        "per_seed": per_seed.round(4).tolist(),
        "nan_episodes": int(nan.sum()),
        "failures": int((~success & ~nan).sum()),
        "successes": int(success.sum()),
        "per_env_success": success.reshape(seeds, envs).astype(int).tolist(),
    }


def evaluate(task, policy_config, pparams, cfg: EvalConfig, params=None, eval_fn=None, progress=None) -> dict:
    """Run the protocol; returns the summary with timing (compile time reported apart). ``progress``, if
    given, hears of the phases: ``progress("compiled", seconds, rollouts, horizon)`` once the program is
    compiled, then ``progress("step", step, done, batch)`` after each policy step of each chunk."""
    params = params or task.default_params()
    chunk = rollout.default_chunk(task.backend, cfg.rollouts, cfg.chunk)
    if cfg.rollouts % chunk:
        raise ValueError(f"seeds x envs = {cfg.rollouts} is not a multiple of chunk = {chunk}")
    keys = jax.device_put(env_keys(cfg.seeds, cfg.envs))
    compile_s = None
    if eval_fn is None:
        step = (lambda t, done, n: progress("step", int(t), int(done), int(n))) if progress else None
        t0 = time.perf_counter()
        eval_fn = make_eval_fn(task, params, policy_config, chunk, cfg.horizon, step).lower(keys, pparams).compile()
        compile_s = time.perf_counter() - t0
        if progress:
            progress("compiled", compile_s, cfg.rollouts, cfg.horizon or task.horizon)
    t0 = time.perf_counter()
    success, nan, steps, reward = jax.block_until_ready(eval_fn(keys, pparams))
    seconds = time.perf_counter() - t0
    out = summarize(np.asarray(success), np.asarray(nan), cfg.seeds, cfg.envs, np.asarray(reward))
    out.update(seconds=round(seconds, 2), mean_steps=float(np.asarray(steps).mean()), rollouts=cfg.rollouts,
               task=task.name, arch=task.arch.name, backend=task.backend)
    if compile_s is not None:
        out["compile_seconds"] = round(compile_s, 2)
    return out


def format_table(rows: list[dict]) -> str:
    lines = [f"{'task':6} {'arch':8} {'success mean':>12} {'sd':>7} {'reward':>7} {'NaN':>4} {'rollouts':>8} "
             f"{'seconds':>8}"]
    for r in rows:
        reward = r.get("mean_reward", np.nan)
        lines.append(f"{r['task']:6} {r['arch']:8} {r['mean']:>12.3f} {r['sd']:>7.3f} {reward:>7.3f} "
                     f"{r['nan_episodes']:>4} {r['rollouts']:>8} {r['seconds']:>8.1f}")
    return "\n".join(lines)
