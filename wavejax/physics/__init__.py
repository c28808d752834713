"""Physics backends: MJX (``physics.mjx``: pure JAX, any device) and mujoco C (``physics.mujoco_c``: the
CPU's fastest). Both offer the same calls, written for one environment, so a task's reset and step, the
actors, the rollout loops, collection, evaluation, sweeps and scans are written once over them.

This package's ``__init__`` imports neither backend: the lower modules (``robot``) import the MJX adapter
alone, and ``tasks`` picks one by name.
"""

from __future__ import annotations

import jax

#: the backends; ``auto`` resolves to mujoco C where JAX's default device is a CPU, MJX elsewhere
BACKENDS = ("mjx", "c")
CHOICES = ("auto",) + BACKENDS


def resolve(backend: str, field: str = "backend") -> str:
    """``backend`` with ``"auto"`` resolved; an unknown name is a ValueError naming ``field``."""
    if backend == "auto":
        return "c" if jax.default_backend() == "cpu" else "mjx"
    if backend not in BACKENDS:
        raise ValueError(f"{field} = {backend!r} is unknown; allowed: {list(CHOICES)}")
    return backend
