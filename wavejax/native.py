"""Rollouts with the physics stepped in mujoco C, the controller and policy kept in JAX: a CPU backend.

On a CPU, MJX's constraint solver costs most of a tick, and mujoco C steps the same model several times
faster (benchmarks/NOTES.md §11). Here every simulation is one ``MjData`` of a ``mujoco.batch.Batch``,
and each policy step is one jitted call: what acts decides (a :class:`Driver`: a policy on what it
remembers, or a scripted teleoperator whose master device closes the wave channel tick by tick), then 25
ticks, each of them the driver's command, the architecture's controller (``controllers.CONTROLLERS``,
vmapped) and an ``io_callback`` that writes the torques, steps the batch once and returns, at the new
state, what the controller and the task's hooks read (:class:`CData`). A tick is the same ``mj_step1`` /
control / ``mj_step2`` split as MJX's ``tasks.base.physics_tick``; what differs is float64 physics and
MuJoCo C's own contact and solver code, so trajectories agree with MJX's closely over a few steps (the
tests check 1e-4 m) and then, in closed loop, part as two float precisions do.

The batch is split over the XLA CPU devices (``shard_map``, one device per core by default; see
``wavejax.cli.set_xla_flags``), each with its own one-thread ``Batch`` for its slice, so one core's
controller overlaps another's physics. A finished episode is frozen as in ``Task.advance``: its results
stay those of the step that ended it, and its simulation is no longer stepped. The host loop stops once
every episode is done.

What the hooks read is found, not listed: :func:`data_fields` traces the controller's kinematics and the
task's ``init_task``, ``update_task``, ``observe`` and ``evaluate`` with a stand-in for the data that records
every field they touch, and each tick returns just those, shaped as MJX's. Tasks with a state of their own
(Wipe's wiped blobs and low-passed tool force) update it after every tick, as ``Task.advance`` does. The
contact wrench on the hand (``robot.contact_wrench``: the ``"force"`` observation, Wipe's tool force) comes
from a contact sensor that :func:`c_model` adds to the C model (``robot.HAND_WRENCH_SENSOR``): MuJoCo C's
net force and torque over the hand's contacts at the last solve, the same quantity MJX's path sums, with
its moment taken in JAX about the TCP of the data at hand (``robot.HAND_CONTACT``).

The timing is MJX's. ``update_task`` sees what ``Task.advance`` gives it after a tick: the new ``qpos`` and
``qvel``, the kinematics of the tick's start and the contact forces of its solve. ``observe`` and
``evaluate`` see the kinematics after the last tick.

What it does not do, and says so (``NotImplementedError``): hooks that read a part of the data mujoco C's
batch cannot return per simulation, or not as MJX lays it out (``mujoco.batch.DATA_FIELDS`` are the ones
it can; MJX's contact list ``d._impl`` and its mass matrix ``qM`` are not), quantities ``mj_step`` leaves
uncomputed (:data:`NOT_STEPPED`), and episode models that set something other than a plain ``MjModel``
array.

A simulation whose state stops being finite, whose torques are not finite, or that MuJoCo C warns is
unstable (bad qpos, qvel, qacc or ctrl; C then resets it to the model's defaults) ends there as a NaN
episode: neither a success nor a failure, as in MJX's path.
"""

from __future__ import annotations

import os
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.experimental import io_callback

from wavejax import controllers, robot as robot_lib, rollout
from wavejax.tasks.base import TICKS, Task, TaskParams, hold_or_ramp

#: MuJoCo C's warnings of an unstable simulation; it resets the simulation's data when it raises them
UNSTABLE = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                           mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADCTRL)]


#: the hand's contact sensor values (9,) in the data from C (``robot.contact_wrench`` reads them)
CONTACT = robot_lib.HAND_CONTACT
#: data that ``mj_step`` computes only for sensors that need it, so a batch's copy of it would be stale
NOT_STEPPED = frozenset({"cacc", "cfrc_int", "cfrc_ext", "subtree_linvel", "subtree_angmom", "qfrc_inverse"})


class CData:
    """One simulation's data from mujoco C as the hooks see it: attribute access, as on ``mjx.Data``, to a
    dict of arrays (the fields :func:`data_fields` found, MJX's shapes, and :data:`CONTACT`)."""

    __slots__ = ("_fields",)

    def __init__(self, fields: dict):
        self._fields = fields

    def __getattr__(self, name):
        try:
            return self._fields[name]
        except KeyError:
            raise AttributeError(f"the mujoco C backend's data has no field {name!r}; it carries "
                                 f"{sorted(self._fields)}") from None


def data_fields(task: Task, with_force: bool) -> dict[str, jax.ShapeDtypeStruct]:
    """The data fields one policy step reads, with MJX's per-environment shapes and dtypes: those of the
    controller's kinematics (``robot.kinematics``, given the mass matrix) and of the task's ``init_task``,
    ``update_task``, ``observe`` (with the contact wrench if ``with_force``) and ``evaluate``.

    Found by tracing them on a stand-in for ``mjx.Data`` that records each attribute read. A field that
    mujoco C's batch cannot return per simulation is a ``NotImplementedError`` naming it.
    """
    from mujoco import batch as mj_batch

    spec, rb = task.spec, task.robot
    read: set[str] = set()

    class Recorder:
        def __init__(self, d):
            self._d = d

        def __getattr__(self, name):
            read.add(name)
            return jnp.zeros(9, jnp.float32) if name == CONTACT else getattr(self._d, name)

    def probe(d, episode):
        rec = Recorder(d)
        m_ep = spec.episode_model(task.model, episode)
        robot_lib.kinematics(None, rb, rec, jnp.zeros((len(rb.arm_dof),) * 2, jnp.float32))
        state = spec.update_task(m_ep, rec, episode, spec.init_task(m_ep, rec, episode))
        zero = jnp.zeros(6, jnp.float32)
        task.observe(m_ep, rec, episode, state, {"u": zero, "v": zero, "xd_r": zero}, with_force=with_force)
        spec.evaluate(m_ep, rec, episode, state)
        return ()

    ts = jax.eval_shape(task.reset, task.default_params(), jax.random.key(0))
    jax.eval_shape(probe, ts.data, ts.episode)
    fields = sorted(read - {CONTACT})
    template = mujoco.MjData(task.mj_model)
    missing = [k for k in fields if k not in mj_batch.DATA_FIELDS or k in NOT_STEPPED
               or np.size(getattr(template, k)) != np.prod(getattr(ts.data, k).shape)]
    if missing:
        raise NotImplementedError(f"task {task.name!r} reads data {missing}, which mujoco C's batch does not return "
                                  "per simulation as MJX lays it out (mujoco.batch.DATA_FIELDS, less those mj_step "
                                  "leaves stale, native.NOT_STEPPED): use the MJX backend")
    out = {k: jax.ShapeDtypeStruct(getattr(ts.data, k).shape, getattr(ts.data, k).dtype) for k in fields}
    if CONTACT in read:
        out[CONTACT] = jax.ShapeDtypeStruct((9,), jnp.float32)
    return out


def c_model(task: Task) -> mujoco.MjModel:
    """The task's ``mj_model`` with the hand's contact sensor (``robot.HAND_WRENCH_SENSOR``) added.

    Built from the registered scene, then every array, solver option and statistic of ``task.mj_model``
    is copied in, so overrides made after its compile (``tasks.set_physics``'s solver options and pair
    dimensions, any edit) carry over. A model whose arrays (other than names and sensors) differ in shape
    from its registered scene's is a ``NotImplementedError``.
    """
    from wavejax import tasks as tasks_lib

    src = task.mj_model
    m = tasks_lib.mj_model(task.name, hand_wrench=True)
    arrays = [k for k in dir(src) if not k.startswith(("_", "name", "sensor_"))
              and isinstance(getattr(src, k), np.ndarray)]
    differ = [k for k in arrays if getattr(m, k).shape != getattr(src, k).shape]
    if differ or m.nsensor != src.nsensor + 1:
        raise NotImplementedError(f"task {task.name!r}'s model is not its registered scene's ({differ[:5]} differ "
                                  "in shape), so the mujoco C backend cannot add its contact sensor to it")
    for k in arrays:
        getattr(m, k)[...] = getattr(src, k)
    for part in ("opt", "stat"):
        for k in dir(getattr(src, part)):
            value = getattr(getattr(src, part), k)
            if k.startswith("_") or callable(value):
                continue
            if isinstance(value, np.ndarray):
                getattr(getattr(m, part), k)[...] = value
            else:
                setattr(getattr(m, part), k, value)
    return m


def mass_gather(mj_model: mujoco.MjModel, dofs) -> np.ndarray:
    """Indices into ``MjData.M`` (sparse rows of the lower triangle) of the dense (len(dofs),)*2 block."""
    where = {}
    for i in range(mj_model.nv):
        start = mj_model.M_rowadr[i]
        for k in range(start, start + mj_model.M_rownnz[i]):
            j = int(mj_model.M_colind[k])
            where[(i, j)] = where[(j, i)] = k
    return np.array([[where[(int(i), int(j))] for j in dofs] for i in dofs])


def episode_fields_fn(task: Task) -> Callable[[Any], dict[str, np.ndarray]]:
    """``episodes -> {name: (n, ...)}``: the ``MjModel`` arrays that ``task.spec.episode_model`` sets, per
    episode, jitted once.

    Found by tracing the hook: an array it leaves alone comes back as the very input, so no task needs
    to list its fields, and only those it sets are computed for the batch. A field it sets that is not a
    plain ``MjModel`` array is a ``NotImplementedError``, not a silent skip.
    """
    found = []

    def probe(model, episode):
        paths = jax.tree_util.tree_flatten_with_path(model)[0]
        out = jax.tree.leaves(task.spec.episode_model(model, episode))
        found[:] = [(i, jax.tree_util.keystr(p).lstrip(".")) for i, ((p, a), b) in enumerate(zip(paths, out))
                    if a is not b]
        return ()

    one = jax.eval_shape(task.spec.sample_episode, task.default_params().ranges, jax.random.key(0))
    jax.eval_shape(probe, task.model, one)
    for _, name in found:
        field = getattr(task.mj_model, name, None) if name.isidentifier() else None
        if not isinstance(field, np.ndarray):
            raise NotImplementedError(f"{task.name}'s episode_model sets {name!r}, which mujoco.batch cannot set "
                                      "per simulation")
    index = [i for i, _ in found]
    values = jax.jit(jax.vmap(lambda ep: [jax.tree.leaves(task.spec.episode_model(task.model, ep))[i]
                                          for i in index]))

    def fields(episodes):
        return {name: np.asarray(v) for (_, name), v in zip(found, values(episodes))}

    return fields


class Physics:
    """A ``mujoco.batch.Batch`` of one slice of the environments, started at given states.

    Args:
      task: the task.
      qpos: (n, nq) initial positions (velocities are zero).
      ctrl: (n, nu) initial controls.
      model_fields: per-simulation model arrays (:func:`episode_fields_fn`).
      read: the data fields to return (:func:`data_fields`); those of ``data_fields(task, True)`` if None.
      model: the C model (:func:`c_model`, made here if None).
      nthread: the batch's threads.
    """

    def __init__(self, task: Task, qpos, ctrl, model_fields: dict, read: dict | None = None,
                 model: mujoco.MjModel | None = None, nthread: int = 1):
        from mujoco import batch as mj_batch

        m, rb = model if model is not None else c_model(task), task.robot
        n = qpos.shape[0]
        self.read = read if read is not None else data_fields(task, with_force=True)
        self.batch = b = mj_batch.Batch(m, nsim=n, nthread=nthread, persistent=True)
        for name, value in model_fields.items():
            b.expand(name)[...] = value
        b.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        b.qpos = np.asarray(qpos, np.float64)
        b.qvel = 0.0
        self.ctrl = b.bind("ctrl")
        self.ctrl[:] = np.asarray(ctrl, np.float64)
        b.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)
        self.views = {k: b.bind(k) for k in set(self.read) - {CONTACT} | {"qpos", "qvel", "M"}}
        if CONTACT in self.read:
            if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, robot_lib.HAND_WRENCH_SENSOR) < 0:
                raise ValueError(f"the model has no {robot_lib.HAND_WRENCH_SENSOR!r} sensor, which the data read "
                                 f"needs ({CONTACT!r}); pass native.c_model(task), or None")
            sensor = m.sensor(robot_lib.HAND_WRENCH_SENSOR)
            self.views["sensordata"] = b.bind("sensordata")
            self.contact_data = slice(int(sensor.adr[0]), int(sensor.adr[0]) + int(sensor.dim[0]))
        self.mass_idx = mass_gather(m, rb.arm_dof)
        self.arm_ctrl, self.finger_ctrl = np.asarray(rb.arm_ctrl), np.asarray(rb.finger_ctrl)
        self.bad = np.zeros(n, bool)       # ended as unstable (the NaN episodes)
        self._warnings = self._unstable_count()

    def _unstable_count(self) -> np.ndarray:
        return self.batch.warning[:, UNSTABLE, 1].sum(-1)

    def warnings(self) -> np.ndarray:
        """(nsim, mjNWARNING) warning counts MuJoCo C has raised for each simulation."""
        return self.batch.warning[..., 1].copy()

    def fields(self) -> dict:
        """The ``read`` fields at the current state, shaped and typed as MJX's, and the arm's mass matrix
        ``"mass"`` (n, 7, 7)."""
        v, n = self.views, self.batch.nsim
        out = {k: np.asarray(v[k], s.dtype).reshape((n,) + s.shape) for k, s in self.read.items() if k != CONTACT}
        if CONTACT in self.read:
            out[CONTACT] = np.asarray(v["sensordata"][:, self.contact_data], np.float32)
        out["mass"] = np.asarray(v["M"][:, self.mass_idx], np.float32)
        return out

    def tick(self, tau, fingers, active):
        """Write the arm torques (n, 7) and finger targets (n,), step the ``active`` (n,) simulations once.

        Returns (:meth:`fields` at the new state, the (n,) flags of simulations ended as unstable so far).
        """
        tau, active = np.asarray(tau), np.asarray(active)
        self.bad |= active & ~np.isfinite(tau).all(-1)
        run = active & ~self.bad
        self.ctrl[:, self.arm_ctrl] = np.where(run[:, None], tau, 0.0)
        if self.finger_ctrl.size:
            self.ctrl[:, self.finger_ctrl] = np.asarray(fingers)[:, None]
        if run.all():
            self.batch.step(stage=mujoco.mjtStage.mjSTAGE_VEL)
        elif run.any():
            self.batch.step(ids=np.flatnonzero(run), stage=mujoco.mjtStage.mjSTAGE_VEL)
        count = self._unstable_count()
        v = self.views
        finite = np.isfinite(v["qpos"]).all(-1) & np.isfinite(v["qvel"]).all(-1)
        self.bad |= run & ((count > self._warnings) | ~finite)
        self._warnings = count
        return self.fields(), self.bad.copy()

class Driver(NamedTuple):
    """What acts in one environment of :class:`Rollouts`, in JAX: a policy (:func:`policy_driver`) or a
    teleoperator (:func:`teleop_driver`).

    - ``init(key, act_input, obs) -> state`` at the reset, ``obs`` the first observation (a dict);
    - ``act(act_input, state, obs, view, key) -> (gripper command, state)`` at each policy step, from the
      observation ``obs`` and ``view`` (the episode and the task's state, under ``_episode`` and ``_task``);
    - ``source(state, controller state, k) -> (command (6,), state)`` at each tick ``k`` of the step, as
      ``Task.advance``'s command source; the state it leaves is the next step's.

    ``with_force``: whether ``obs`` holds the contact wrench ``"force"``.
    """

    init: Callable
    act: Callable
    source: Callable
    with_force: bool


def policy_driver(task: Task, memory, obs_keys: tuple) -> Driver:
    """An actor that acts on what it remembers, as ``rollout.policy_actor`` runs a policy.

    ``memory`` (a ``policy.Memory``: ``policy.memory(config)`` for a learned policy, or
    ``policy.window_memory(context, act)`` for a scripted actor that reads its history) gives an action (7,)
    (6-D command, gripper) or (6,) for one environment from ``act_input`` (the policy's params, the same for
    the whole batch) and the ``obs_keys`` entries of each new observation (``policy.flatten_obs``), with the
    actor's own last action as the previous action (``task.arch.action_obs[0]``). The command is held or
    ramped from the last action to the new one as the architecture says.
    """
    from wavejax import policy

    obs_keys, prev_key = tuple(obs_keys), task.arch.action_obs[0]
    hold = hold_or_ramp(task.arch.interpolate)

    def flat(obs, last):
        return policy.flatten_obs({**obs, prev_key: last}, obs_keys)

    def init(key, act_input, obs):
        del key, act_input
        zero = jnp.zeros(6, jnp.float32)
        return memory.init(flat(obs, zero).shape[-1]), zero, zero

    def step(act_input, state, obs, view, key):
        del view, key
        mstate, _, last = state
        action, mstate = memory.step(act_input, mstate, flat(obs, last))
        grip = action[6] if action.shape[-1] > 6 else jnp.float32(0.0)
        return grip, (mstate, last, action[:6])

    def source(state, cs, k):
        return hold(state[1:], cs, k)[0], state

    return Driver(init, step, source, with_force="force" in obs_keys)


def teleop_driver(task: Task, params: TaskParams, operator, master=None) -> Driver:
    """A scripted operator (``wavejax.operators``) moving a virtual master device, whose waves reach the
    robot, as ``rollout.teleop_actor`` runs one live: the operator sees the whole observation (the contact
    wrench included) and the scene, and the master closes the channel tick by tick on the slave's
    reflected wave."""
    from wavejax import teleop

    mp = (master or teleop.MasterConfig()).arrays()
    b = params.gains.b

    def init(key, act_input, obs):
        del act_input, obs
        return operator.init(key), teleop.init_master(), jnp.zeros(6, jnp.float32)

    def step(act_input, state, obs, view, key):
        del act_input
        op_state, ms, _ = state
        velocity, grip, op_state = operator.step(op_state, {**obs, **view}, key)
        return grip, (op_state, ms, velocity)

    def source(state, cs, k):
        op_state, ms, velocity = state
        u_m, ms = teleop.master_source(mp, b, velocity)(ms, cs, k)
        return u_m, (op_state, ms, velocity)

    return Driver(init, step, source, with_force=True)


class TickPacking:
    """One array each way for a tick's callback: a callback's cost grows with its operands and results (about
    0.5 ms for the four operands and eleven results of a Lift tick at 250 simulations, 0.2 ms packed, on a 2-core
    EPYC; ``benchmarks/NOTES.md`` §18), so the torques, finger targets, active flags and device index go in as
    one (n, 7 + 3) float32 array and every field, with the unstable flags, comes back as one (n, W) float32.

    Args:
      fields: one device's batch of :meth:`Physics.fields` (arrays or shape structs, leading axis n), whose
        float32 fields set the layout.
    """

    def __init__(self, fields: dict):
        bad = [f"{k} ({v.dtype})" for k, v in fields.items() if v.dtype != jnp.float32]
        if bad:
            raise TypeError(f"the tick's data fields must be float32 to be packed; got {bad}")
        self.n = n = next(iter(fields.values())).shape[0]
        self.names = sorted(fields)
        self.shapes = [fields[k].shape[1:] for k in self.names]
        self.sizes = [int(np.prod(sh)) for sh in self.shapes]
        self.offsets = np.cumsum([0] + self.sizes).tolist()
        self.out_shape = jax.ShapeDtypeStruct((n, self.offsets[-1] + 1), jnp.float32)

    # in JAX
    def pack_in(self, shard, tau, fingers, active) -> jax.Array:
        col = lambda x: jnp.asarray(x, jnp.float32).reshape(self.n, 1)  # noqa: E731
        return jnp.concatenate([tau.astype(jnp.float32), col(fingers), col(active),
                                jnp.broadcast_to(jnp.asarray(shard, jnp.float32), (self.n, 1))], axis=1)

    def unpack(self, x: jax.Array) -> tuple[dict, jax.Array]:
        f = {k: x[:, o:o + size].reshape((self.n,) + sh)
             for k, sh, size, o in zip(self.names, self.shapes, self.sizes, self.offsets)}
        return f, x[:, -1] > 0.5

    # on the host
    @staticmethod
    def shard(x) -> int:
        return int(np.asarray(x)[0, -1])

    @staticmethod
    def unpack_in(x) -> tuple:
        x = np.asarray(x)
        return x[:, :-3], x[:, -3], x[:, -2] > 0.5

    def pack_out(self, fields: dict, bad) -> np.ndarray:
        out = np.empty(self.out_shape.shape, np.float32)
        for k, size, o in zip(self.names, self.sizes, self.offsets):
            out[:, o:o + size] = fields[k].reshape(self.n, size)
        out[:, -1] = bad
        return out


class Carry(NamedTuple):
    """The state of a batch between policy steps (leading axis: environments)."""

    ctrl: controllers.ControllerState
    data: dict          # Physics.fields
    episode: Any
    task: Any           # the task's own state (Wipe's WipeState; () for Lift and Door)
    actor: Any          # the driver's state
    obs: dict           # the observation after the last step
    gripper: jax.Array  # (n,)
    success: jax.Array
    reward: jax.Array
    nan: jax.Array
    done: jax.Array
    t: jax.Array


class Rollouts:
    """Batched rollouts of a :class:`Driver`, physics in mujoco C.

    Environment ``i`` starts as ``rollout`` starts one from ``keys[i]`` (``rollout.episode_keys``): the
    reset from the first key, the driver's state from the second, and the driver's key at step ``t`` is
    the third split ``horizon`` ways, as in ``rollout.run_episodes``. So an evaluation here and one in MJX
    see the same environments, and a teleoperator the same keys.

    Args:
      task: the task (any whose hooks read what :func:`data_fields` can provide: Lift, Door, Wipe).
      params: the task's params.
      driver: what acts (:func:`policy_driver`, :func:`teleop_driver`).
      horizon: policy steps per episode; the task's if None. :meth:`run` may override it (no recompile).
      devices: XLA CPU devices to split the batch over (the most that divides the batch, up to this); all
        local CPU devices if None.
      nthread: threads of each device's ``Batch``; the CPUs divided among the devices if None.
      record: whether :meth:`run` returns each step's records, as ``rollout.run_episodes`` does.
    """

    def __init__(self, task: Task, params: TaskParams, driver: Driver, horizon: int | None = None,
                 devices: int | None = None, nthread: int | None = None, record: bool = False):
        self.task, self.params, self.driver, self.record = task, params, driver, bool(record)
        self.with_force = driver.with_force
        self.horizon = int(horizon or task.horizon)
        self.cpus = jax.devices("cpu")
        self.devices = min(devices or len(self.cpus), len(self.cpus))
        self.nthread = nthread
        self.read = data_fields(task, self.with_force)
        self.model = c_model(task)
        self._reset = jax.jit(jax.vmap(lambda p, key: task.reset(p, rollout.episode_keys(key)[0]), in_axes=(None, 0)))
        self._step_keys = jax.jit(lambda keys, horizon: jax.random.key_data(jax.vmap(
            lambda k: jax.random.split(rollout.episode_keys(k)[2], horizon))(keys)), static_argnums=1)
        self._episode_fields = episode_fields_fn(task)
        self._steps: dict[int, Callable] = {}
        self._inits: dict[int, Callable] = {}
        self._sims: list[Physics] = []

    # --- one environment's pieces, in JAX (f: one simulation's Physics.fields) -----------------------
    def _m_ep(self, episode):
        return self.task.spec.episode_model(self.task.model, episode)

    def _kinematics(self, f):
        return robot_lib.kinematics(None, self.task.robot, CData(f), f["mass"])

    def _observe(self, f, episode, state, means):
        return self.task.observe(self._m_ep(episode), CData(f), episode, state, means, with_force=self.with_force)

    def _init_task(self, f, episode):
        return self.task.spec.init_task(self._m_ep(episode), CData(f), episode)

    def _update_task(self, f, episode, state):
        return self.task.spec.update_task(self._m_ep(episode), CData(f), episode, state)

    def _evaluate(self, f, episode, state):
        return self.task.spec.evaluate(self._m_ep(episode), CData(f), episode, state)

    # --- the jitted programs, one per device count ---------------------------------------------------
    def _mesh(self, shards):
        return jax.sharding.Mesh(np.array(self.cpus[:shards]), ("batch",))

    def _sharded(self, fn, shards, in_specs, donate=()):
        P = jax.sharding.PartitionSpec
        return jax.jit(jax.shard_map(fn, mesh=self._mesh(shards), in_specs=in_specs, out_specs=P("batch"),
                                     check_vma=False), donate_argnums=donate)

    def _init_fn(self, shards):
        if shards not in self._inits:
            driver = self.driver

            def init(f, episode, gripper, keys, act_input):
                n = gripper.shape[0]
                _, k_actor, _ = jax.vmap(rollout.episode_keys)(keys)
                cs = jax.vmap(lambda f: controllers.init_state(self._kinematics(f)))(f)
                state = jax.vmap(self._init_task)(f, episode)
                zero = jnp.zeros((n, 6), jnp.float32)
                obs = jax.vmap(self._observe)(f, episode, state, {"u": zero, "v": zero, "xd_r": zero})
                actor = jax.vmap(driver.init, in_axes=(0, None, 0))(k_actor, act_input, obs)
                false = jnp.zeros(n, bool)
                return Carry(ctrl=cs, data=f, episode=episode, task=state, actor=actor, obs=obs, gripper=gripper,
                             success=false, reward=jnp.zeros(n, jnp.float32), nan=false, done=false,
                             t=jnp.zeros(n, jnp.int32))

            P = jax.sharding.PartitionSpec
            self._inits[shards] = self._sharded(init, shards, (P("batch"),) * 4 + (P(),))
        return self._inits[shards]

    def _step_fn(self, shards):
        if shards in self._steps:
            return self._steps[shards]
        task, params, driver, record = self.task, self.params, self.driver, self.record
        controller = controllers.CONTROLLERS[task.arch.controller]
        tau_limit = jnp.asarray(task.robot.tau_limit, jnp.float32)
        sims = self._sims

        def step(c: Carry, act_input, horizon, key_data):
            width = c.t.shape[0]
            packing = TickPacking(c.data)

            def host_tick(x):
                f, bad = sims[packing.shard(x)].tick(*packing.unpack_in(x))
                return packing.pack_out(f, bad)

            keys = jax.random.wrap_key_data(key_data)
            view = {"_episode": c.episode, "_task": c.task}
            grip, actor = jax.vmap(driver.act, in_axes=(None, 0, 0, 0, 0))(act_input, c.actor, c.obs, view, keys)
            gripper = jax.vmap(task.move_gripper)(c.gripper, grip)
            fingers = jax.vmap(task.finger_target)(gripper)
            shard = jax.lax.axis_index("batch")
            active = ~c.done

            def tick(carry, k):
                cs, f, state, actor, _ = carry
                command, actor = jax.vmap(driver.source, in_axes=(0, 0, None))(actor, cs, k)

                def control(cs, f, command):
                    kin = self._kinematics(f)
                    tau, cs = controller(params.gains, cs, command, kin, tau_limit=tau_limit, loop=task.loop)
                    return tau, cs, kin.twist

                tau, cs, twist = jax.vmap(control)(cs, f, command)
                start = f
                x = io_callback(host_tick, packing.out_shape, packing.pack_in(shard, tau, fingers, active))
                f, bad = packing.unpack(x)
                # as Task.advance's update_task sees the tick: the new state, the kinematics of its start and
                # the contact forces of its solve
                after = {**start, **{k: f[k] for k in ("qpos", "qvel", CONTACT) if k in f}}
                state = jax.vmap(self._update_task)(after, c.episode, state)
                return (cs, f, state, actor, bad), {"command": command, "u": cs.u, "v": cs.v, "xd_r": cs.xd_r,
                                                    "xd_e": twist}

            (cs, f, state, actor, bad), ticks = jax.lax.scan(
                tick, (c.ctrl, c.data, c.task, actor, jnp.zeros(width, bool)), jnp.arange(TICKS, dtype=jnp.float32))
            means = {k: v.mean(0) for k, v in ticks.items() if k != "command"}
            obs = jax.vmap(self._observe)(f, c.episode, state, means)
            success, reward, failed = jax.vmap(self._evaluate)(f, c.episode, state)
            finite = ~bad
            t = c.t + 1
            keep = lambda old, nw: rollout.freeze(~c.done, nw, old)
            out = Carry(ctrl=cs, data=f, episode=c.episode, task=keep(c.task, state), actor=keep(c.actor, actor),
                        obs=keep(c.obs, obs), gripper=gripper,
                        success=keep(c.success, success & finite),
                        reward=keep(c.reward, jnp.where(finite, reward, 0.0)),
                        nan=keep(c.nan, bad), done=c.done | success | failed | bad | (t >= horizon),
                        t=keep(c.t, t))
            if not record:
                return out, {}
            # what rollout.run_episodes records of a step, for each environment
            rec = {"obs": c.obs, **means, "u_ticks": jnp.swapaxes(ticks["command"], 0, 1),
                   "gripper": jnp.asarray(grip, jnp.float32), "valid": ~c.done, "success": out.success, "nan": out.nan}
            return out, rec

        P = jax.sharding.PartitionSpec
        # the carry is donated: what the driver remembers (a stream policy's cache) is then updated in place
        self._steps[shards] = self._sharded(step, shards, (P("batch"), P(), P(), P("batch")), donate=(0,))
        return self._steps[shards]

    def _cache_size(self) -> int:
        """Programs compiled for the policy step, over every device count used (as a jitted function's)."""
        return sum(f._cache_size() for f in self._steps.values())

    # --- the host loop -------------------------------------------------------------------------------
    def run(self, keys, act_input, horizon: int | None = None) -> dict:
        """Reset an environment per key and run every one until it is done or ``horizon`` (the one given
        at construction if None).

        Returns numpy arrays over environments: ``success``, ``nan``, ``steps`` (policy steps taken),
        ``reward`` (the task's final reward), ``qpos`` (n, nq) at the end, ``warnings`` (n, mjNWARNING),
        MuJoCo C's warning counts, and ``task``, the task's own state at the end (a pytree of arrays). With
        ``record``, also ``records``: those of ``rollout.run_episodes`` (n, T, ...), ``T`` the steps run
        until every episode was done.
        """
        horizon = int(horizon or self.horizon)
        if horizon < 1:
            raise ValueError(f"horizon = {horizon}; must be >= 1")
        n = keys.shape[0]
        shards = rollout.shard_count(n, 1, self.devices)
        width = n // shards
        nthread = self.nthread or max(1, (os.cpu_count() or 1) // shards)
        ts = self._reset(self.params, keys)
        qpos, ctrl = np.asarray(ts.data.qpos), np.asarray(ts.data.ctrl)
        fields = self._episode_fields(ts.episode)
        part = lambda x, i: x[i * width:(i + 1) * width]
        # in place: the jitted step's callback (host_tick) reads this very list
        self._sims[:] = [Physics(self.task, part(qpos, i), part(ctrl, i), {k: part(v, i) for k, v in fields.items()},
                                 self.read, self.model, nthread) for i in range(shards)]
        per_sim = [s.fields() for s in self._sims]
        f = {k: np.concatenate([x[k] for x in per_sim]) for k in per_sim[0]}
        carry = self._init_fn(shards)(f, ts.episode, ts.gripper, keys, act_input)
        # the driver's keys, (n, horizon, 2) uint32 on the host: passed as key data, since typed keys made the
        # step compile a second program on the next run (JAX 0.10.2)
        step_keys = np.asarray(self._step_keys(keys, horizon))
        step = self._step_fn(shards)
        records = []
        for i in range(horizon):
            carry, rec = step(carry, act_input, np.int32(horizon), step_keys[:, i])
            if self.record:
                records.append(jax.tree.map(np.asarray, rec))
            if np.asarray(carry.done).all():
                break
        out = {"success": np.asarray(carry.success), "nan": np.asarray(carry.nan), "steps": np.asarray(carry.t),
               "reward": np.asarray(carry.reward), "qpos": np.concatenate([s.views["qpos"] for s in self._sims]),
               "warnings": np.concatenate([s.warnings() for s in self._sims]),
               "task": jax.tree.map(np.asarray, carry.task)}
        if self.record:
            out["records"] = jax.tree.map(lambda *steps: np.stack(steps, 1), *records)
        return out


def make_eval_fn(task: Task, params: TaskParams, policy_config, horizon: int | None = None,
                 devices: int | None = None, nthread: int | None = None):
    """``(keys, policy params) -> (success, nan, steps, reward)``, as ``evaluate.make_eval_fn`` returns, with
    the physics in mujoco C. The whole batch runs at once (no chunks)."""
    from wavejax import policy

    runner = Rollouts(task, params, policy_driver(task, policy.memory(policy_config), policy_config.obs_keys),
                      horizon, devices, nthread)

    def fn(keys, pparams):
        r = runner.run(keys, pparams)
        return r["success"], r["nan"], r["steps"], r["reward"]

    fn._cache_size = runner._cache_size  # as a jitted function has it (benchmarks/protocol.py checks it)
    return fn
