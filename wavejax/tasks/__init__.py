"""The task registry: one name -> one task module. ``make("lift", arch="WA")`` builds a Task."""

from __future__ import annotations

import dataclasses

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


def mj_model(name: str):
    """The task's ``mujoco.MjModel``: its scene, with its tool in place of the gripper where it has one."""
    module = get(name)
    return load_model(module.SCENE, tool=getattr(module, "TOOL", None))


def make(name: str, arch: str = "WA", loop: str | None = None, horizon: int | None = None,
         controller_config: controllers.ControllerConfig | None = None) -> Task:
    """Build a registered task bound to an architecture.

    Args:
      name: task name, one of ``REGISTRY``.
      arch: architecture name (see ``wavejax.architectures``).
      loop: wave loop ("closed_form", "delayed" or "published"); overrides ``controller_config.loop``.
      horizon: policy steps per episode; the task's default if None.
      controller_config: gains; the published ones if None.
    """
    module = get(name)
    model = mj_model(name)
    kwargs = {} if horizon is None else {"horizon": int(horizon)}
    if horizon is not None and horizon < 1:
        raise ValueError(f"horizon = {horizon}; must be >= 1")
    spec = module.make_spec(model, **kwargs)
    config = controller_config or controllers.ControllerConfig()
    if loop is not None:
        config = dataclasses.replace(config, loop=loop)
    return build(spec, model, arch=arch, controller_config=config)


__all__ = ["REGISTRY", "TICKS", "Task", "TaskParams", "TaskState", "get", "make", "mj_model"]
