"""Episodes at 20 Hz over the 500 Hz loop, for any actor, batched with vmap.

An *actor* decides each policy step and runs it through ``Task.advance`` (or ``Task.step``):

* :func:`teleop_actor`: a scripted operator moving the wave-teleoperation master (demonstrations);
* :func:`replay_actor`: the per-tick waves of a recorded demonstration, open loop;
* a learned policy (see ``wavejax.policy``) through the same interface.

:func:`run_episode` is the one loop that collection, replay, training-time rollouts and final evaluation
share. It is written for one environment; :func:`batched` vmaps it over keys in chunks.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from wavejax import teleop
from wavejax.tasks.base import Task, TaskParams, TaskState


class Actor(NamedTuple):
    init: Callable      # (key) -> actor state
    step: Callable      # (actor state, task state, key) -> (task state, actor state, gripper cmd, ticks)


def teleop_actor(task: Task, params: TaskParams, operator,
                 master: teleop.MasterConfig | None = None) -> Actor:
    """A scripted operator drives the master device; the waves that reach the robot are the labels."""
    mp = (master or teleop.MasterConfig()).arrays()

    def init(key):
        return operator.init(key), teleop.init_master()

    def step(astate, ts: TaskState, key):
        op_state, ms = astate
        vel, grip, op_state = operator.step(op_state, ts.obs, key)
        source = teleop.master_source(mp, params.gains.b, vel)
        ts, ms, ticks = task.advance(params, ts, grip, source, ms)
        return ts, (op_state, ms), grip, ticks

    return Actor(init, step)


def replay_actor(task: Task, params: TaskParams, u_ticks: jax.Array, gripper: jax.Array) -> Actor:
    """Replay recorded per-tick commands ``u_ticks`` (T, 25, 6) and gripper commands (T,) open loop.

    Steps past the end of the recording repeat a zero command with the last gripper command.
    """
    T = u_ticks.shape[0]

    def init(key):
        del key
        return ()

    def step(astate, ts: TaskState, key):
        del key
        i = jnp.minimum(ts.t, T - 1)
        live = ts.t < T
        commands = jnp.where(live, u_ticks[i], 0.0)
        source = lambda ss, cs, k: (ss[k.astype(jnp.int32)], ss)
        ts, _, ticks = task.advance(params, ts, gripper[i], source, commands)
        return ts, astate, gripper[i], ticks

    return Actor(init, step)


def run_episode(task: Task, params: TaskParams, actor: Actor, key: jax.Array, horizon: int | None = None):
    """Reset and run one episode for ``horizon`` policy steps (the task's by default).

    Returns:
      (final task state, records) where records are stacked over steps (T, ...):
      ``obs`` (the observation the actor saw), ``u``, ``v``, ``xd_r`` (means over the step's 25 ticks),
      ``xd_e``, ``u_ticks`` (25, 6) per-tick commands, ``gripper``, ``valid`` (the episode was still
      running when the step began), ``success`` and ``nan`` after the step.
    """
    horizon = horizon or task.horizon
    k_reset, k_actor, k_steps = jax.random.split(key, 3)
    ts = task.reset(params, k_reset)
    astate = actor.init(k_actor)

    def body(carry, k):
        ts, astate = carry
        new, astate, grip, ticks = actor.step(astate, ts, k)
        rec = {
            "obs": ts.obs,
            "u": jnp.mean(ticks["u"], 0), "v": jnp.mean(ticks["v"], 0), "xd_r": jnp.mean(ticks["xd_r"], 0),
            "xd_e": jnp.mean(ticks["xd_e"], 0),
            "u_ticks": ticks["command"], "gripper": jnp.asarray(grip, jnp.float32),
            "valid": ~ts.done, "success": new.success, "nan": new.nan,
        }
        return (new, astate), rec

    (ts, _), recs = jax.lax.scan(body, (ts, astate), jax.random.split(k_steps, horizon))
    return ts, recs


def batched(fn: Callable, xs, chunk: int):
    """``vmap(fn)`` over the leading axis of ``xs``, run as ``lax.map`` over chunks of ``chunk``.

    Chunking bounds memory and avoids a CPU deadlock seen with very wide vmapped scans. The leading size
    must be a multiple of ``chunk``.
    """
    n = jax.tree.leaves(xs)[0].shape[0]
    if n % chunk:
        raise ValueError(f"batch = {n} is not a multiple of chunk = {chunk}")
    xs = jax.tree.map(lambda x: x.reshape((n // chunk, chunk) + x.shape[1:]), xs)
    out = jax.lax.map(jax.vmap(fn), xs)
    return jax.tree.map(lambda x: x.reshape((n,) + x.shape[2:]), out)
