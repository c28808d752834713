"""The task registry: one name -> one task module. ``make("lift", arch="WA")`` builds a Task."""

from __future__ import annotations

import dataclasses

import mujoco

from wavejax import controllers
from wavejax.robot import load_model
from wavejax.tasks import door, lift, wipe
from wavejax.tasks.base import TICKS, Task, TaskParams, TaskState, build

#: name -> module with SCENE, make_spec and optionally TOOL (a tool file that replaces the gripper)
REGISTRY = {"lift": lift, "door": door, "wipe": wipe}


def get(name: str, field: str = "task"):
    """The registered task module ``name``; an unknown one is a ValueError naming ``field``, the value and
    the allowed names."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"{field} = {name!r} is unknown; allowed: {sorted(REGISTRY)}") from None


#: the constraint solver's options (``mjOption`` fields) that ``make(physics=...)`` may override, with the
#: values MJX accepts. The tasks' own are in their scene files (Newton, 6 iterations, 8 line-search).
SOLVERS = {"cg": mujoco.mjtSolver.mjSOL_CG, "newton": mujoco.mjtSolver.mjSOL_NEWTON}
PHYSICS_OPTIONS = ("iterations", "ls_iterations", "tolerance", "ls_tolerance", "solver")


def set_physics(model: mujoco.MjModel, physics: dict) -> mujoco.MjModel:
    """Override the solver options of ``model`` in place (see :data:`PHYSICS_OPTIONS`) and return it."""
    for key, value in physics.items():
        if key not in PHYSICS_OPTIONS:
            raise ValueError(f"physics[{key!r}] is unknown; allowed: {list(PHYSICS_OPTIONS)}")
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
    """``["iterations=3", "solver=cg"]`` -> ``{"iterations": 3, "solver": "cg"}`` (command lines)."""
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"physics option {item!r} is not KEY=VALUE; keys: {list(PHYSICS_OPTIONS)}")
        out[key] = value if key == "solver" else (int(value) if key.endswith("iterations") else float(value))
    set_physics(load_model(get("lift").SCENE), out)  # validate now, with the offending name
    return out


def mj_model(name: str, physics: dict | None = None):
    """The task's ``mujoco.MjModel``: its scene, with its tool in place of the gripper where it has one,
    and the solver options ``physics`` overridden (:func:`set_physics`)."""
    module = get(name)
    return set_physics(load_model(module.SCENE, tool=getattr(module, "TOOL", None)), physics or {})


def make(name: str, arch: str = "WA", loop: str | None = None, horizon: int | None = None,
         controller_config: controllers.ControllerConfig | None = None, physics: dict | None = None) -> Task:
    """Build a registered task bound to an architecture.

    Args:
      name: task name, one of ``REGISTRY``.
      arch: architecture name (see ``wavejax.architectures``).
      loop: wave loop ("closed_form", "delayed" or "published"); overrides ``controller_config.loop``.
      horizon: policy steps per episode; the task's default if None.
      controller_config: gains; the published ones if None.
      physics: constraint-solver options to override, e.g. ``{"iterations": 3, "ls_iterations": 4}``
        (:data:`PHYSICS_OPTIONS`); the scene file's if None.
    """
    module = get(name)
    model = mj_model(name, physics)
    kwargs = {} if horizon is None else {"horizon": int(horizon)}
    if horizon is not None and horizon < 1:
        raise ValueError(f"horizon = {horizon}; must be >= 1")
    spec = module.make_spec(model, **kwargs)
    config = controller_config or controllers.ControllerConfig()
    if loop is not None:
        config = dataclasses.replace(config, loop=loop)
    return build(spec, model, arch=arch, controller_config=config)


__all__ = ["PHYSICS_OPTIONS", "REGISTRY", "SOLVERS", "TICKS", "Task", "TaskParams", "TaskState", "get", "make",
           "mj_model", "parse_physics", "set_physics"]
