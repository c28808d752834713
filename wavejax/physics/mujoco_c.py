"""The mujoco C physics backend: each simulation an ``MjData`` of a ``mujoco.batch.Batch``, stepped in C
(docs/design.md#one-simulation-core-two-backends).

An environment's data is a :class:`CData`: the fields the controller and the task's hooks read (found by
:func:`fields_read`; MJX's shapes, float32) copied out of C, and the id of the simulation holding the float64 state.
A tick is one ``io_callback`` whose batching rule (``jax.custom_batching``) hands the whole batch to C: one call per
chunk under ``vmap``, ``lax.map`` and ``shard_map``, not one per environment. Each batched ``start`` makes one
:class:`Group` of simulations, keyed by their sim ids, that later ticks of those ids step; a state whose group was
started again since is refused, not stepped on the newer one. A simulation whose state or controls stop being
finite, or that MuJoCo C warns is unstable (bad qpos, qvel, qacc or ctrl; C then resets it), ends as a NaN episode.
"""

from __future__ import annotations

import functools
import os
import threading
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.experimental import io_callback
from mujoco import batch as mj_batch

from wavejax import robot as robot_lib
from wavejax.physics import Backend, mjx as mjx_backend

NAME = "c"
#: MuJoCo C's warnings of an unstable simulation; it resets the simulation's data when it raises them
UNSTABLE = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                           mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADCTRL)]
#: the field of :class:`CData` that carries the hand's contact sensor values (9,) (``robot.contact_wrench``)
CONTACT = robot_lib.HAND_CONTACT
#: the field of :class:`CData` that carries the arm's (7, 7) joint-space inertia
MASS = "arm_mass"
#: groups of simulations kept at once; starting more ends the oldest
MAX_GROUPS = 64
#: data that ``mj_step`` computes only for sensors that need it, so a batch's copy of it would be stale
NOT_STEPPED = frozenset({"cacc", "cfrc_int", "cfrc_ext", "subtree_linvel", "subtree_angmom", "qfrc_inverse"})


@jax.tree_util.register_pytree_node_class
class CData:
    """One environment's data from mujoco C, as the hooks see it: attribute access (as on ``mjx.Data``) to
    ``view``, the fields of the tick's moment (see :func:`make`); ``fresh`` the fields at the state after the
    last step; ``sim`` the simulation's id, ``gen`` its start's number, ``bad`` whether it ended unstable."""

    __slots__ = ("view", "fresh", "sim", "gen", "bad")

    def __init__(self, view: dict, fresh: dict, sim, gen, bad):
        self.view, self.fresh, self.sim, self.gen, self.bad = view, fresh, sim, gen, bad

    def tree_flatten(self):
        return (self.view, self.fresh, self.sim, self.gen, self.bad), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        del aux
        return cls(*children)

    def __getattr__(self, name):
        if name.startswith("__") or name in CData.__slots__:
            raise AttributeError(name)
        try:
            return self.view[name]
        except KeyError:
            raise AttributeError(f"the mujoco C backend's data has no field {name!r}; it carries "
                                 f"{sorted(self.view)}") from None


def fields_read(probe: Callable, m, d_example, episode_example) -> dict[str, jax.ShapeDtypeStruct]:
    """The data fields ``probe(m, d, episode)`` reads (what one policy step reads: the controller's kinematics,
    the task's hooks, the observation), with MJX's per-environment shapes: traced on a stand-in for
    ``d_example`` (an ``mjx.Data`` of shape structs) that records each attribute read and answers
    :data:`CONTACT` and :data:`MASS` with their shapes."""
    read: set[str] = set()

    class Recorder:
        def __init__(self, d):
            self._d = d

        def __getattr__(self, name):
            read.add(name)
            if name == CONTACT:
                return jnp.zeros(9, jnp.float32)
            if name == MASS:
                return jnp.zeros((7, 7), jnp.float32)
            return getattr(self._d, name)

    jax.eval_shape(lambda d, ep: probe(m, Recorder(d), ep) and (), d_example, episode_example)
    fields = sorted(read - {CONTACT, MASS} | {"qpos", "qvel"})
    missing = [k for k in fields if k not in mj_batch.DATA_FIELDS or k in NOT_STEPPED]
    if missing:
        raise NotImplementedError(f"the task reads data {missing}, which mujoco C's batch does not return per "
                                  "simulation (mujoco.batch.DATA_FIELDS, less those mj_step leaves stale): use "
                                  "--backend mjx")
    out = {k: jax.ShapeDtypeStruct(getattr(d_example, k).shape, getattr(d_example, k).dtype) for k in fields}
    out[CONTACT] = jax.ShapeDtypeStruct((9,), jnp.float32)
    out[MASS] = jax.ShapeDtypeStruct((7, 7), jnp.float32)
    return out


def episode_fields(episode_model: Callable, m, episode_example) -> list[tuple[int, str]]:
    """``[(leaf index, MjModel field name)]`` of the model arrays ``episode_model(m, episode)`` sets, found by
    tracing: an array the hook leaves alone comes back as the very input (:func:`make` refuses the rest)."""
    found = []

    def probe(model, episode):
        paths = jax.tree_util.tree_flatten_with_path(model)[0]
        out = jax.tree.leaves(episode_model(model, episode))
        found[:] = [(i, jax.tree_util.keystr(p).lstrip(".")) for i, ((p, a), b) in enumerate(zip(paths, out))
                    if a is not b]
        return ()

    jax.eval_shape(probe, m, episode_example)
    return found


def with_sensor(src: mujoco.MjModel, sensored: mujoco.MjModel) -> mujoco.MjModel:
    """``sensored`` (``src``'s scene compiled with the hand's contact sensor) with every array, solver
    option and statistic of ``src`` copied in, so edits made to ``src`` after its compile carry over."""
    m = sensored
    arrays = [k for k in dir(src) if not k.startswith(("_", "name", "sensor_"))
              and isinstance(getattr(src, k), np.ndarray)]
    differ = [k for k in arrays if getattr(m, k).shape != getattr(src, k).shape]
    if differ or m.nsensor != src.nsensor + 1:
        raise NotImplementedError(f"the model is not its registered scene's ({differ[:5]} differ in shape), so "
                                  "the mujoco C backend cannot add its contact sensor to it")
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


class Layout:
    """Where each field sits in the one float32 row per simulation that a callback returns (a callback's
    cost grows with its operands and results, so everything goes as one array each way)."""

    def __init__(self, read: dict):
        self.names = sorted(read)
        self.shapes = [tuple(read[k].shape) for k in self.names]
        self.dtypes = [read[k].dtype for k in self.names]
        self.sizes = [int(np.prod(sh)) for sh in self.shapes]
        self.offsets = np.cumsum([0] + self.sizes).tolist()
        self.width = self.offsets[-1] + 3        # the fields, then the sim id, the bad flag, the start's number

    def unpack(self, row: jax.Array) -> tuple[dict, jax.Array, jax.Array, jax.Array]:
        """(fields, bad flag, start number, sim id) of one row."""
        f = {k: row[o:o + n].reshape(sh).astype(dt)
             for k, sh, dt, n, o in zip(self.names, self.shapes, self.dtypes, self.sizes, self.offsets)}
        return f, row[-2] > 0.5, row[-1].astype(jnp.int32), row[-3].astype(jnp.int32)


class Group:
    """The simulations one batched ``start`` made: a ``Batch`` and its bookkeeping. A later start of the same
    ids restarts it (:meth:`restart`) rather than allocating a new ``Batch``, the larger part of a start."""

    def __init__(self, sims: "Simulations", ids: np.ndarray):
        s = self.owner = sims
        self.ids = ids
        self.batch = b = mj_batch.Batch(s.model, nsim=len(ids), nthread=s.nthread(), persistent=True)
        self.ctrl = b.bind("ctrl")
        self.views = {k: b.bind(k) for k in set(s.layout.names) - {CONTACT, MASS} | {"qpos", "qvel", "M"}}
        self.views["sensordata"] = b.bind("sensordata")

    def restart(self, gen: int, model_values: dict, qpos, ctrl) -> None:
        """Start the simulations again from ``qpos`` at rest, with their model arrays set to ``model_values``."""
        b, self.gen = self.batch, gen
        for name, value in model_values.items():
            b.expand(name)[...] = value
        b.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        b.qpos = np.asarray(qpos, np.float64)
        b.qvel = 0.0
        self.ctrl[:] = np.asarray(ctrl, np.float64)
        b.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)
        self.bad = np.zeros(len(self.ids), bool)
        self.warned = self._unstable()

    def _unstable(self) -> np.ndarray:
        return self.batch.warning[:, UNSTABLE, 1].sum(-1)

    def rows(self) -> np.ndarray:
        lay, v, n = self.owner.layout, self.views, len(self.ids)
        out = np.empty((n, lay.width), np.float32)
        for k, size, o in zip(lay.names, lay.sizes, lay.offsets):
            if k == CONTACT:
                value = v["sensordata"][:, self.owner.contact]
            elif k == MASS:
                value = v["M"][:, self.owner.mass_idx]
            else:
                value = v[k]
            out[:, o:o + size] = np.asarray(value).reshape(n, size)
        out[:, -3] = self.ids
        out[:, -2] = self.bad
        out[:, -1] = self.gen
        return out

    def step(self, ctrl: np.ndarray, active: np.ndarray) -> np.ndarray:
        self.bad |= active & ~np.isfinite(ctrl).all(-1)
        run = active & ~self.bad
        self.ctrl[run] = ctrl[run]
        if run.all():
            self.batch.step(stage=mujoco.mjtStage.mjSTAGE_VEL)
        elif run.any():
            self.batch.step(ids=np.flatnonzero(run), stage=mujoco.mjtStage.mjSTAGE_VEL)
        warned = self._unstable()
        finite = np.isfinite(self.views["qpos"]).all(-1) & np.isfinite(self.views["qvel"]).all(-1)
        self.bad |= run & ((warned > self.warned) | ~finite)
        self.warned = warned
        return self.rows()

    def warnings(self) -> np.ndarray:
        """(n, mjNWARNING) the warning counts MuJoCo C raised for each simulation."""
        return self.batch.warning[..., 1].copy()


class Simulations:
    """The process's simulations of one backend, in groups (see the module docstring)."""

    def __init__(self, model: mujoco.MjModel, layout: Layout, field_names: list[str], arm_dof):
        self.model, self.layout, self.field_names = model, layout, field_names
        sensor = model.sensor(robot_lib.HAND_WRENCH_SENSOR)
        self.contact = slice(int(sensor.adr[0]), int(sensor.adr[0]) + int(sensor.dim[0]))
        self.mass_idx = mass_gather(model, arm_dof)
        self.groups: dict[int, Group] = {}   # first sim id -> its group
        self.owner = np.full(0, -1, np.int64)  # sim id -> the first id of the group that holds it
        self.gens = 0
        self.lock = threading.Lock()

    @staticmethod
    def nthread() -> int:
        """Threads of a group's batch: the CPUs shared among the devices that step groups at once."""
        return max(1, (os.cpu_count() or 1) // max(1, len(jax.devices("cpu"))))

    def start(self, x: np.ndarray) -> np.ndarray:
        """Start the simulations of rows ``x`` (n, 1 + nq + nu + model fields) and return their rows."""
        x = np.asarray(x)
        ids = x[:, 0].astype(np.int64)
        nq, nu = self.model.nq, self.model.nu
        qpos, ctrl = x[:, 1:1 + nq], x[:, 1 + nq:1 + nq + nu]
        values, o = {}, 1 + nq + nu
        for name in self.field_names:
            shape = getattr(self.model, name).shape
            size = int(np.prod(shape))
            values[name] = x[:, o:o + size].reshape((len(ids),) + shape)
            o += size
        with self.lock:
            self.gens += 1
            gen = self.gens
            if len(np.unique(ids)) < len(ids):
                # ids that repeat (a vmap of one environment's reset, every one sim 0): fresh ones instead,
                # which the states carry from here on
                ids = len(self.owner) + np.arange(len(ids))
            if ids.max() >= len(self.owner):
                self.owner = np.concatenate([self.owner, np.full(ids.max() + 1 - len(self.owner), -1)])
            group = self.groups.get(int(ids[0]))
            if group is None or len(group.ids) != len(ids) or (group.ids != ids).any():
                for key in set(self.owner[ids].tolist()) - {-1}:   # groups that lose a simulation end
                    self.owner[self.owner == key] = -1
                    self.groups.pop(key, None)
                group = Group(self, ids)
                self.owner[ids] = ids[0]
                self.groups[int(ids[0])] = group
            group.restart(gen, values, qpos, ctrl)
            while len(self.groups) > MAX_GROUPS:  # the oldest go: a state of theirs is refused, by name
                key = min(self.groups, key=lambda k: self.groups[k].gen)
                self.owner[self.owner == key] = -1
                del self.groups[key]
        return group.rows()

    def group(self, ids: np.ndarray, gens: np.ndarray) -> Group:
        group = self.groups.get(int(ids[0])) if len(self.owner) > ids.max() else None
        if (group is None or len(group.ids) != len(ids) or (group.ids != ids).any()
                or (gens != group.gen).any()):
            raise RuntimeError(f"mujoco C backend: simulations {ids[:4].tolist()}... were not started together, or "
                               "were started again since this state was made: step a state only with the batch "
                               "layout that started it")
        return group

    def tick(self, x: np.ndarray) -> np.ndarray:
        """Step rows ``x`` (n, 3 + nu): sim id, start number, active flag, then the controls."""
        x = np.asarray(x)
        ids, gens, active = x[:, 0].astype(np.int64), x[:, 1].astype(np.int64), x[:, 2] > 0.5
        return self.group(ids, gens).step(x[:, 3:].astype(np.float64), active)

    def warnings(self, ids) -> np.ndarray:
        """(n, mjNWARNING) MuJoCo C's warning counts of simulations ``ids``."""
        rows = []
        for i in np.asarray(ids, np.int64):
            group = self.groups[int(self.owner[i])]
            rows.append(group.warnings()[int(np.flatnonzero(group.ids == i)[0])])  # ids need not be sorted
        return np.stack(rows)


#: the most float32 values one callback operand carries: XLA's CPU runtime copies a larger one asynchronously,
#: which deadlocked with callbacks on several CPU devices at once (docs/performance.md#one-core)
OPERAND_LIMIT = 8192


def host_call(fn: Callable, width: int) -> Callable:
    """``x (B, W) -> fn(x) (B, width)`` float32 through ``io_callback``, batch-first under ``vmap``: a vmap of
    it (at any depth) folds the mapped axes into B, so C sees the whole batch in one call. ``x`` travels in
    pieces of at most :data:`OPERAND_LIMIT` values and is joined again on the host."""

    def joined(*pieces, shape):
        return fn(np.concatenate([np.asarray(p) for p in pieces]).reshape(shape))

    @jax.custom_batching.custom_vmap
    def call(x):
        flat = x.reshape(-1)
        pieces = [flat[i:i + OPERAND_LIMIT] for i in range(0, flat.shape[0], OPERAND_LIMIT)]
        return io_callback(functools.partial(joined, shape=x.shape),
                           jax.ShapeDtypeStruct((x.shape[0], width), jnp.float32), *pieces)

    @call.def_vmap
    def _(axis_size, in_batched, x):
        del in_batched  # x is the only operand; a vmap that does not map it never calls this rule
        flat = call(x.reshape((axis_size * x.shape[1],) + x.shape[2:]))
        return flat.reshape((axis_size, x.shape[1], width)), True

    return call


def make(mj_model: mujoco.MjModel, sensored: mujoco.MjModel, robot, probe: Callable, episode_model: Callable,
         episode_example) -> Backend:
    """The mujoco C backend of ``mj_model``.

    Args:
      mj_model: the task's model (the one MJX would run).
      sensored: the same scene compiled with the hand's contact sensor (``robot.load_model(hand_wrench=True)``).
      robot: the scene's ``robot.Robot``.
      probe: ``probe(m, d, episode)`` runs everything one policy step reads of the data (:func:`fields_read`).
      episode_model: the task's ``episode_model`` hook.
      episode_example: an episode's shape structs (``jax.eval_shape`` of the task's ``sample_episode``).
    """
    m = mjx_backend.put_model(mj_model)
    d_example = mjx_backend.data_shapes(m)
    read = fields_read(probe, m, d_example, episode_example)
    layout = Layout(read)
    found = episode_fields(episode_model, m, episode_example)
    for _, name in found:
        if not (name.isidentifier() and isinstance(getattr(mj_model, name, None), np.ndarray)):
            raise NotImplementedError(f"the task's episode_model sets {name!r}, which mujoco.batch cannot set per "
                                      "simulation: use --backend mjx")
    sims = Simulations(with_sensor(mj_model, sensored), layout, [name for _, name in found], robot.arm_dof)
    start_call = host_call(sims.start, layout.width)
    tick_call = host_call(sims.tick, layout.width)
    index = [i for i, _ in found]

    def start(m_ep, qpos, ctrl, sim=0):
        leaves = jax.tree.leaves(m_ep)
        values = [jnp.ravel(leaves[i]).astype(jnp.float32) for i in index]
        x = jnp.concatenate([jnp.asarray(sim, jnp.float32)[None], qpos.astype(jnp.float32),
                             ctrl.astype(jnp.float32), *values])
        f, bad, gen, sim = layout.unpack(start_call(x[None])[0])
        return CData(f, f, sim, gen, bad)

    def sense(m_ep, d):
        del m_ep
        return CData(d.fresh, d.fresh, d.sim, d.gen, d.bad)

    def advance(m_ep, d, ctrl, active=True):
        del m_ep
        x = jnp.concatenate([jnp.stack([d.sim.astype(jnp.float32), d.gen.astype(jnp.float32),
                                        jnp.asarray(active, jnp.float32)]), ctrl.astype(jnp.float32)])
        f, bad, _, _ = layout.unpack(tick_call(x[None])[0])
        # as MJX's data after its Euler update: the new state, the kinematics of the tick's start and the
        # contact forces of its solve
        view = {**d.view, "qpos": f["qpos"], "qvel": f["qvel"], CONTACT: f[CONTACT]}
        return CData(view, f, d.sim, d.gen, bad)

    def finite(d):
        return ~d.bad & jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))

    def arm_mass(m_ep, robot, d):
        del m_ep, robot
        return d.view[MASS]

    return Backend(NAME, m, start, sense, advance, sense, finite, arm_mass, sims, read)  # settle: sense
