"""Physics backends: MJX (``physics.mjx``: pure JAX, any device) and mujoco C (``physics.mujoco_c``: the
CPU's fastest), with the same calls for one environment, so everything above is written once over them.
This ``__init__`` imports neither: ``robot`` imports the MJX adapter alone, and ``tasks`` picks one by name.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax

#: the backends; ``auto`` resolves to mujoco C where JAX's default device is a CPU, MJX elsewhere
BACKENDS = ("mjx", "c")
CHOICES = ("auto",) + BACKENDS


class Backend(NamedTuple):
    """A physics backend bound to one scene: the moments of a 2 ms tick, for one environment (vmap to batch).

    ``start(m, qpos, ctrl, sim)`` an episode's data at rest, after the position and velocity stages;
    ``sense(m, d)`` the position and velocity stages (what the controller reads); ``advance(m, d, ctrl,
    active)`` actuation, acceleration, the constraint solve and the Euler update; ``settle(m, d)`` the
    kinematics of the state after the last tick, for the observation; ``finite(d)`` whether the state is
    still finite (and stable); ``arm_mass(m, robot, d)`` the arm's (7, 7) joint-space inertia.
    """

    name: str
    model: Any               # the mjx.Model the task's hooks read (episode_model edits it)
    start: Callable
    sense: Callable
    advance: Callable
    settle: Callable
    finite: Callable
    arm_mass: Callable
    sims: Any = None         # mujoco C: the process's simulations (physics.mujoco_c.Simulations)
    read: Any = None         # mujoco C: the data fields the task reads, with MJX's shapes


def resolve(backend: str, field: str = "backend") -> str:
    """``backend`` with ``"auto"`` resolved; an unknown name is a ValueError naming ``field``."""
    if backend == "auto":
        return "c" if jax.default_backend() == "cpu" else "mjx"
    if backend not in BACKENDS:
        raise ValueError(f"{field} = {backend!r} is unknown; allowed: {list(CHOICES)}")
    return backend
