"""The task registry: one name -> one :class:`Entry`; ``make("lift", arch="WA")`` builds a Task."""

from __future__ import annotations

import dataclasses
from types import ModuleType
from typing import Callable, NamedTuple

import mujoco

from wavejax import controllers, physics as physics_lib
from wavejax.robot import load_model
from wavejax.tasks import door, lift, operators, wipe
from wavejax.tasks.base import TICKS, Task, TaskParams, TaskState, build

class Entry(NamedTuple):
    """Everything a task's name stands for (the paper's success rates are in ``results/paper/paper.json``)."""

    module: ModuleType       # SCENE, make_spec and optionally TOOL (a tool file that replaces the gripper)
    operator: Callable[[], operators.Operator]   # its scripted teleoperator
    paper_size: dict         # the policy's size in the paper (PolicyConfig fields)
    paper_demos: tuple       # the demonstration counts of the paper's rows for the task (docs/spec.md §7)
    success_threshold: float  # training stops once in-training rollouts succeed this often (docs/spec.md §6)


REGISTRY = {
    "lift": Entry(lift, operators.lift_operator, dict(layers=4, heads=8, embed=256, hidden=256, context=60), (200,),
                  0.9),
    "door": Entry(door, operators.door_operator, dict(layers=6, heads=8, embed=512, hidden=512, context=60), (300, 500),
                  0.9),
    "wipe": Entry(wipe, operators.wipe_operator, dict(layers=8, heads=12, embed=768, hidden=768, context=60), (500,),
                  0.5),
}
#: the policy size that trains on a laptop CPU in minutes, for every task
CPU_SIZE = dict(layers=2, heads=4, embed=64, hidden=128, context=10)
#: ``--size`` names: ``cpu``, ``paper`` (the task's own in the paper)
SIZES = ("cpu", "paper")


def entry(name: str, field: str = "task") -> Entry:
    """The registry's entry ``name``; for an unknown one, a ValueError that names ``field``."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"{field} = {name!r} is unknown; allowed: {sorted(REGISTRY)}") from None


def operator(name: str) -> operators.Operator:
    """The scripted teleoperator of task ``name``."""
    return entry(name).operator()


def model_size(name: str, size: str) -> dict:
    """The PolicyConfig fields of ``size`` (:data:`SIZES`) for task ``name``."""
    if size == "cpu":
        return dict(CPU_SIZE)
    if size == "paper":
        return dict(entry(name).paper_size)
    raise ValueError(f"size = {size!r} is unknown; allowed: {list(SIZES)}")


#: what ``make(physics=...)`` may override, with the values MJX accepts: the constraint solver's ``mjOption``
#: fields (the scenes': docs/spec.md §5.1), and ``guard_condim``, the contact dimension of the ``guard_*`` pairs
#: that only keep the robot out of the table (Lift's hand and pads): 3 in the scenes (friction), or 1,
#: frictionless with a quarter of the constraint rows.
SOLVERS = {"cg": mujoco.mjtSolver.mjSOL_CG, "newton": mujoco.mjtSolver.mjSOL_NEWTON}
PHYSICS_OPTIONS = ("iterations", "ls_iterations", "tolerance", "ls_tolerance", "solver", "guard_condim")
GUARD_PREFIX = "guard_"


def set_physics(model: mujoco.MjModel, physics: dict) -> mujoco.MjModel:
    """Override the solver options of ``model`` in place (see :data:`PHYSICS_OPTIONS`) and return it."""
    for key, value in physics.items():
        if key not in PHYSICS_OPTIONS:
            raise ValueError(f"physics[{key!r}] is unknown; allowed: {list(PHYSICS_OPTIONS)}")
        if key == "guard_condim":
            if value not in (1, 3):
                raise ValueError(f"physics['guard_condim'] = {value!r}; allowed: 1 (frictionless) or 3 "
                                 "(the scenes')")
            for i in range(model.npair):
                if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_PAIR, i) or "").startswith(GUARD_PREFIX):
                    model.pair_dim[i] = int(value)
            continue
        if key == "solver":
            if value not in SOLVERS:
                raise ValueError(f"physics['solver'] = {value!r}; allowed: {sorted(SOLVERS)} (MJX has no PGS)")
            value = SOLVERS[value]
        elif key in ("iterations", "ls_iterations"):
            if int(value) != value or value < 1:
                raise ValueError(f"physics[{key!r}] = {value!r}; must be an integer >= 1")
            value = int(value)
        elif not float(value) >= 0:
            raise ValueError(f"physics[{key!r}] = {value!r}; must be >= 0")
        setattr(model.opt, key, value)
    return model


def parse_physics(items) -> dict:
    """``["iterations=3", "solver=cg"]`` (command lines) or ``"iterations=3,solver=cg"`` (configs, see
    :func:`physics_text`) -> ``{"iterations": 3, "solver": "cg"}``; checked against a scene."""
    if isinstance(items, str):
        items = [i for i in items.split(",") if i.strip()]
    out = {}
    for item in items or ():
        item = item.strip()
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"physics option {item!r} is not KEY=VALUE; keys: {list(PHYSICS_OPTIONS)}")
        try:
            out[key] = value if key == "solver" else (int(value) if key.endswith(("iterations", "condim"))
                                                      else float(value))
        except ValueError:
            raise ValueError(f"physics option {item!r}: {value!r} is not a number") from None
    set_physics(load_model(lift.SCENE), out)  # validate now, with the offending name
    return out


def physics_text(physics: dict | None) -> str:
    """The canonical ``key=value,...`` form of solver overrides (what a config or manifest records);
    ``""`` for none. :func:`parse_physics` reads it back."""
    physics = physics or {}
    bad = sorted(set(physics) - set(PHYSICS_OPTIONS))
    if bad:
        raise ValueError(f"physics{bad} is unknown; allowed: {list(PHYSICS_OPTIONS)}")
    return ",".join(f"{k}={physics[k]}" for k in PHYSICS_OPTIONS if k in physics)


def mj_model(name: str, physics: dict | None = None, hand_wrench: bool = False):
    """The task's ``mujoco.MjModel``: its scene with its tool (if any) for the gripper, ``physics`` overridden
    (:func:`set_physics`), and with the hand's contact sensor if ``hand_wrench`` (for mujoco C)."""
    module = entry(name).module
    return set_physics(load_model(module.SCENE, tool=getattr(module, "TOOL", None), hand_wrench=hand_wrench),
                       physics or {})


def make(name: str, arch: str = "WA", loop: str | None = None, horizon: int | None = None,
         controller_config: controllers.ControllerConfig | None = None, physics: dict | None = None,
         backend: str = "mjx") -> Task:
    """Build a registered task bound to an architecture.

    Args:
      name: task name, one of ``REGISTRY``.
      arch: architecture name (see ``wavejax.architectures``).
      loop: wave loop ("closed_form", "delayed" or "published"); overrides ``controller_config.loop``.
      horizon: policy steps per episode; the task's default if None.
      controller_config: gains; the published ones if None.
      physics: constraint-solver options to override, e.g. ``{"iterations": 3, "ls_iterations": 4}``
        (:data:`PHYSICS_OPTIONS`); the scene file's if None.
      backend: where the physics runs (``wavejax.physics``): ``"mjx"``, ``"c"`` (mujoco C), or ``"auto"``
        (mujoco C on a CPU, MJX elsewhere).
    """
    backend = physics_lib.resolve(backend)
    model = mj_model(name, physics)
    if horizon is not None and horizon < 1:
        raise ValueError(f"horizon = {horizon}; must be >= 1")
    spec = entry(name).module.make_spec(model, **({} if horizon is None else {"horizon": int(horizon)}))
    config = controller_config or controllers.ControllerConfig()
    if loop is not None:
        config = dataclasses.replace(config, loop=loop)
    sensored = mj_model(name, physics, hand_wrench=True) if backend == "c" else None
    return build(spec, model, arch=arch, controller_config=config, backend=backend, sensored=sensored)


__all__ = ["CPU_SIZE", "Entry", "PHYSICS_OPTIONS", "REGISTRY", "SIZES", "SOLVERS", "TICKS", "Task", "TaskParams",
           "TaskState", "entry", "make", "mj_model", "model_size", "operator", "parse_physics", "physics_text",
           "set_physics"]
