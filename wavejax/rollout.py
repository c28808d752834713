"""Episodes at 20 Hz over the 500 Hz loop, for any actor, batched with vmap (docs/design.md#the-loop-and-the-actors).

An *actor* decides each policy step and runs it through ``Task.advance``: :func:`teleop_actor` (a scripted
operator on the wave-teleoperation master, or the open-loop replay of a :class:`Script`) or a learned policy
(:func:`policy_actor`). :func:`run_episode` (a fixed horizon, with records) and :func:`run_until_done` (until
the episode ends) run one environment on the task's backend; :func:`run_episodes` and
:func:`run_until_done_batch` compute the same over a batch, and :func:`batched` runs a batch in chunks over the
local devices. Every environment of a batch carries a simulation id (``sims``), unique over the batch, under
which mujoco C's backend keeps its float64 state in the process (MJX ignores it).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from wavejax import parallel, policy, teleop
from wavejax.tasks.base import Task, TaskParams, TaskState, hold_or_ramp


class Actor(NamedTuple):
    """``init(key, actor input) -> actor state``; ``step(actor input, actor state, task state, key) -> (task
    state, actor state, gripper cmd, ticks)``. The input (a policy's params, a replay's script) goes to every
    step, not into the state, so under ``vmap`` an input shared by the batch stays one array rather than a copy
    per environment (docs/performance.md#c-backend-tick)."""

    init: Callable
    step: Callable


class Script(NamedTuple):
    """Recorded commands that override a teleoperation actor's own: replayed through the program that
    collected (only this data differs), an episode is reproduced bitwise on CPU in the same batch layout."""

    u_ticks: jax.Array   # (T, 25, 6) per-tick waves
    gripper: jax.Array   # (T,) gripper commands
    active: jax.Array    # () bool: use the recording instead of the operator


def empty_script(horizon: int) -> Script:
    """The script of a live (not replayed) episode."""
    return Script(jnp.zeros((horizon, 25, 6), jnp.float32), jnp.zeros((horizon,), jnp.float32), jnp.bool_(False))


def teleop_actor(task: Task, params: TaskParams, operator, master: teleop.MasterConfig | None = None) -> Actor:
    """A scripted operator drives the master device; the waves that reach the robot are the labels. The
    input is a :class:`Script`: when active, its waves and gripper commands reach the robot instead (the
    operator and master still run, unseen)."""
    mp = (master or teleop.MasterConfig()).arrays()

    def init(key, script: Script):
        del script
        return operator.init(key), teleop.init_master()

    def step(script: Script, astate, ts: TaskState, key):
        op_state, ms = astate
        # The operator sees the scene as a person does (the blobs left on the table, say): the observation
        # plus the episode and the task state, under keys no policy or dataset reads.
        view = dict(ts.obs, _episode=ts.episode, _task=ts.task)
        vel, grip, op_state = operator.step(op_state, view, key)
        i = jnp.minimum(ts.t, script.gripper.shape[0] - 1)
        grip = jnp.where(script.active, script.gripper[i], grip)
        master = teleop.master_source(mp, params.gains.b, vel)

        def source(ms, cs, k):
            u_m, ms = master(ms, cs, k)
            return jnp.where(script.active, script.u_ticks[i, k.astype(jnp.int32)], u_m), ms

        ts, ms, ticks = task.advance(params, ts, grip, source, ms)
        return ts, (op_state, ms), grip, ticks

    return Actor(init, step)


def episode_keys(key: jax.Array):
    """An episode's keys from its own: (the reset's, the actor's, the one its steps' keys come from)."""
    return tuple(jax.random.split(key, 3))


def _start(task: Task, key: jax.Array, sim, params: TaskParams, actor: Actor, actor_input):
    """An episode's reset task state (in simulation ``sim``), actor state, and its steps' key."""
    k_reset, k_actor, k_steps = episode_keys(key)
    return task.reset(params, k_reset, sim), actor.init(k_actor, actor_input), k_steps


def _step(actor: Actor, actor_input, ts: TaskState, astate, key: jax.Array):
    """One policy step and what it records: (task state, actor state, records)."""
    new, astate, grip, ticks = actor.step(actor_input, astate, ts, key)
    rec = {k: jnp.mean(ticks[k], 0) for k in ("u", "v", "xd_r", "xd_e")}
    rec.update(obs=ts.obs, u_ticks=ticks["command"], gripper=jnp.asarray(grip, jnp.float32), valid=~ts.done,
               success=new.success, nan=new.nan)
    return new, astate, rec


def run_episode(task: Task, params: TaskParams, actor: Actor, key: jax.Array, actor_input=None,
                horizon: int | None = None):
    """Reset and run one episode for ``horizon`` policy steps (the task's by default), handing
    ``actor_input`` to ``actor.init`` and every step.

    Returns:
      (final task state, records) where records are stacked over steps (T, ...):
      ``obs`` (the observation the actor saw), ``u``, ``v``, ``xd_r``, ``xd_e`` (means over the step's 25
      ticks), ``u_ticks`` (25, 6) per-tick commands, ``gripper``, ``valid`` (the episode was still
      running when the step began), ``success`` and ``nan`` after the step.
    """
    horizon = horizon or task.horizon
    ts, astate, k_steps = _start(task, key, 0, params, actor, actor_input)

    def body(carry, k):
        ts, astate, rec = _step(actor, actor_input, *carry, k)
        return (ts, astate), rec

    (ts, _), recs = jax.lax.scan(body, (ts, astate), jax.random.split(k_steps, horizon))
    return ts, recs


# --- batches -----------------------------------------------------------------------------------------
# run_episodes and run_until_done_batch compute vmap of run_episode and run_until_done with the loop written over
# the vmapped step, which traces 2-3x faster (docs/performance.md#tracing); their rounding may differ (~1e-4).

#: ``setup(x) -> (params, actor, actor input)`` of one environment, from its entry of the batch's ``xs``
Setup = Callable[[object], tuple]


def _batch_start(task: Task, setup: Setup, keys, xs, sims):
    """:func:`_start` of every environment of a batch (simulation ids ``0, 1, ...`` if ``sims`` is None)."""
    sims = jnp.arange(keys.shape[0], dtype=jnp.int32) if sims is None else sims
    return jax.vmap(lambda key, x, sim: _start(task, key, sim, *setup(x)))(keys, xs, sims)


def run_episodes(task: Task, setup: Setup, keys: jax.Array, xs=None, horizon: int | None = None, sims=None):
    """:func:`run_episode` over a batch: environment ``i`` runs from ``keys[i]`` with ``setup(xs[i])``'s
    params, actor and actor input, in simulation ``sims[i]`` (``0, 1, ...`` if None; see the module
    docstring). Returns (final task states (B, ...), records (B, T, ...))."""
    horizon = horizon or task.horizon
    ts, astate, k_steps = _batch_start(task, setup, keys, xs, sims)

    def body(carry, k):
        ts, astate, rec = jax.vmap(lambda x, ts, astate, k: _step(*setup(x)[1:], ts, astate, k))(xs, *carry, k)
        return (ts, astate), rec

    step_keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, horizon))(k_steps), 0, 1)
    (ts, _), recs = jax.lax.scan(body, (ts, astate), step_keys)
    return ts, jax.tree.map(lambda r: jnp.swapaxes(r, 0, 1), recs)


def freeze(live, new, old):
    """``new`` where ``live`` (B,), ``old`` elsewhere, leaf by leaf."""
    return jax.tree.map(lambda n, o: jnp.where(live.reshape(live.shape + (1,) * (n.ndim - 1)), n, o), new, old)


def run_until_done_batch(task: Task, setup: Setup, keys: jax.Array, xs=None, horizon: int | None = None,
                         sims=None, progress: Callable | None = None):
    """:func:`run_until_done` over a batch (environments as in :func:`run_episodes`): one ``while_loop``
    until all are done (or ``horizon``, which may be traced: one program for every horizon up to the task's),
    a finished one's state kept. ``progress(step, done, batch)``, if given, is called on the host after every
    policy step (a ``jax.debug.callback``) with the step reached and how many of the batch are done."""
    horizon = task.horizon if horizon is None else horizon
    ts, astate, k_steps = _batch_start(task, setup, keys, xs, sims)

    def one(x, ts, astate, k_steps, i):  # one environment's step: (task state, actor state)
        _, actor, actor_input = setup(x)
        return actor.step(actor_input, astate, ts, jax.random.fold_in(k_steps, i))[:2]

    running = lambda c: (c[2] < horizon) & ~c[0].done  # noqa: E731

    def body(c):
        ts, astate = jax.vmap(one)(xs, c[0], c[1], k_steps, c[2])
        c = freeze(running(c), (ts, astate, c[2] + 1), c)
        if progress is not None:
            jax.debug.callback(progress, jnp.max(c[2]), jnp.sum(c[0].done | (c[2] >= horizon)), keys.shape[0])
        return c

    i = jnp.zeros(keys.shape[0], jnp.int32)
    ts, _, _ = jax.lax.while_loop(lambda c: jnp.any(running(c)), body, (ts, astate, i))
    return ts


#: widest MJX chunk spread over several CPU devices (wider run on one; mujoco C has no such limit): at chunk 250
#: a 2-device MJX rollout hung in XLA's CPU runtime (docs/performance.md#cpu-devices-and-chunks)
MAX_SHARDED_CPU_CHUNK = 100
#: MJX's default chunk: rollouts vmapped at once (wider costs compile time and memory, gains little on a CPU)
MJX_CHUNK = 50


def shard_count(chunks: int, chunk: int = 1, devices: int | None = None, backend: str = "mjx") -> int:
    """How many devices a batch of ``chunks`` chunks of width ``chunk`` is spread over: the most (up to
    all local devices) that divides ``chunks``, so every device runs the same number of whole chunks;
    one on CPU for MJX chunks wider than :data:`MAX_SHARDED_CPU_CHUNK`."""
    if backend == "mjx" and chunk > MAX_SHARDED_CPU_CHUNK and jax.default_backend() == "cpu":
        return 1
    return parallel.most_dividing(chunks, devices)


def default_chunk(backend: str, n: int, chunk: int | None = None) -> int:
    """The chunk a batch of ``n`` rollouts runs in: ``chunk`` if given; else for MJX on a CPU the widest
    divisor of ``n`` up to :data:`MJX_CHUNK`, and elsewhere (mujoco C, whose ticks are one C call per chunk,
    and MJX on an accelerator, which a narrow chunk leaves mostly idle) one chunk per device."""
    if chunk is not None:
        return min(chunk, n)
    if backend == "c" or jax.default_backend() != "cpu":
        return n // shard_count(n, 1, backend=backend)
    return max(c for c in range(1, min(MJX_CHUNK, n) + 1) if n % c == 0)


def batched(fn: Callable, xs, chunk: int, per_chunk: bool = False, backend: str = "mjx"):
    """``vmap(fn)`` over the leading axis of ``xs`` (a multiple of ``chunk``), run as ``lax.map`` over chunks
    of ``chunk`` spread over :func:`shard_count` local devices. With ``per_chunk``, ``fn(xs_chunk, sims_chunk)``
    is already batched (as :func:`run_episodes` is) and is given the chunk's simulation ids (their places in
    the whole batch). ``fn`` may close over arrays (even tracers of an enclosing ``jit``): they are replicated.

    Each device runs whole chunks of exactly ``chunk`` environments, so an environment gets the same vmap
    width and program, and the same results, whatever the device count; chunking also bounds memory.
    """
    n = jax.tree.leaves(xs)[0].shape[0]
    if n % chunk:
        raise ValueError(f"batch = {n} is not a multiple of chunk = {chunk}")
    sims = jnp.arange(n, dtype=jnp.int32)

    def run(xs, sims):
        m = sims.shape[0]
        split = lambda x: x.reshape((m // chunk, chunk) + x.shape[1:])  # noqa: E731
        one = (lambda a: fn(*a)) if per_chunk else (lambda a: jax.vmap(fn)(a[0]))
        out = jax.lax.map(one, (jax.tree.map(split, xs), split(sims)))
        return jax.tree.map(lambda x: x.reshape((m,) + x.shape[2:]), out)

    shards = shard_count(n // chunk, chunk, backend=backend)
    if shards == 1:
        return run(xs, sims)
    spec = jax.sharding.PartitionSpec("batch")
    return jax.shard_map(run, mesh=parallel.mesh(shards, "batch"), in_specs=spec, out_specs=spec,
                         check_vma=False)(xs, sims)


def memory_actor(task: Task, params: TaskParams, memory: policy.Memory, obs_keys: tuple, interpolate=None,
                 latency=0) -> Actor:
    """An actor that acts at 20 Hz on what its ``policy.Memory`` remembers of the ``obs_keys`` entries of its
    observations, its action (7,) (6-D command, gripper) or (6,) held or ramped as ``interpolate`` says (the
    architecture's if None). ``interpolate`` and ``latency`` [control ticks] may be traced, so a sweep can vmap
    them (:func:`wavejax.tasks.base.hold_or_ramp`); the actor input goes to ``memory.step`` (a policy's params,
    so checkpoints can be batched)."""
    prev_key = task.arch.action_obs[0]  # the previous action: prev_xd_r (MA) or prev_u (wave archs)
    obs_keys = tuple(obs_keys)
    obs_dim = sum(task.obs_spec()[k].shape[-1] for k in obs_keys)

    def init(key, act_input):
        del key, act_input
        return memory.init(obs_dim)

    def step(act_input, mstate, ts: TaskState, key):
        del key
        with jax.named_scope("policy"):
            action, mstate = memory.step(act_input, mstate, policy.flatten_obs(ts.obs, obs_keys))
        if action.shape[0] == 6:
            action = jnp.concatenate([action, jnp.zeros(1)])
        source = hold_or_ramp(task.arch.interpolate if interpolate is None else interpolate, latency)
        new, _, ticks = task.advance(params, ts, action[6], source, (ts.command, action[:6]))
        # The previous action observed is the policy's own last output: the demonstrations' entry is the
        # previous label, but a ramped rollout's tick-mean would be half a step stale (docs/spec.md §6.1).
        prev = jnp.where(new.done & ts.done, new.obs[prev_key], action[:6])
        new = new._replace(obs={**new.obs, prev_key: prev})
        return new, mstate, action[6], ticks

    return Actor(init, step)


def policy_actor(task: Task, params: TaskParams, config, interpolate=None, latency=0) -> Actor:
    """A learned policy (``wavejax.policy``) acting at 20 Hz: :func:`memory_actor` over what
    ``policy.memory(config)`` remembers (its window, or its stream's keys and values), given its params."""
    return memory_actor(task, params, policy.memory(config), config.obs_keys, interpolate, latency)


def run_until_done(task: Task, params: TaskParams, actor: Actor, key: jax.Array, actor_input=None,
                   horizon: int | None = None) -> TaskState:
    """Reset and run one episode until it is done (or ``horizon``), recording nothing: a ``while_loop``, so
    under vmap a batch stops once every episode in it is done."""
    horizon = horizon or task.horizon
    ts, astate, k_steps = _start(task, key, 0, params, actor, actor_input)

    def cond(carry):
        ts, _, i = carry
        return (i < horizon) & ~ts.done

    def body(carry):
        ts, astate, i = carry
        ts, astate, _, _ = actor.step(actor_input, astate, ts, jax.random.fold_in(k_steps, i))
        return ts, astate, i + 1

    ts, _, _ = jax.lax.while_loop(cond, body, (ts, astate, jnp.int32(0)))
    return ts
