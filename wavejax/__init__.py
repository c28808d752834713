"""wavejax: wave-variable imitation learning for the Franka Panda, in JAX with MuJoCo (MJX or mujoco C).

Importing it first sets XLA's CPU flags (``wavejax.env``); the public calls are in ``wavejax.api``.
"""

from importlib import metadata as _metadata

from wavejax import env as _env

_env.configure()

from wavejax.api import (collect_demos, evaluate_checkpoint, load_policy, make_task,  # noqa: E402
                         scan_hyperparameters, sweep_checkpoints, train_policy)


def _version() -> str:
    try:
        return _metadata.version("wavejax")
    except _metadata.PackageNotFoundError:
        return "unknown"


__version__ = _version()
__all__ = ["collect_demos", "evaluate_checkpoint", "load_policy", "make_task", "scan_hyperparameters",
           "sweep_checkpoints", "train_policy", "__version__"]
