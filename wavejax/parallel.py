"""Local devices: how many a batch is split over, their 1-D meshes, and placing trees on them. Rollouts
(``rollout.batched``: axis ``"batch"``) and training (``train``: axis ``"data"``) both split their batch over
the most local devices, up to all, that divide it, so every device takes an equal share.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def most_dividing(n: int, devices: int | None = None) -> int:
    """The most devices, up to ``devices`` (all local ones if None) and up to ``n``, that divide ``n``."""
    devices = devices or jax.local_device_count()
    return max(k for k in range(1, min(devices, n) + 1) if n % k == 0)


def mesh(n: int, axis: str) -> jax.sharding.Mesh | None:
    """The 1-D mesh (axis ``axis``) of the first ``n`` local devices; None for one device (unsharded)."""
    local = jax.local_device_count()
    if n > local:
        raise ValueError(f"devices = {n}, but there are {local} local devices (on a CPU, WAVEJAX_CPU_DEVICES sets "
                         "how many; see wavejax.env)")
    return None if n == 1 else jax.sharding.Mesh(np.array(jax.local_devices()[:n]), (axis,))


def replicate(tree, mesh):
    """``tree`` placed on every device of ``mesh`` (unchanged for None), as params and optimiser state are
    before the first epoch: a jitted epoch given uncommitted arrays compiles again for its replicated outputs."""
    if mesh is None:
        return tree
    return jax.device_put(tree, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))


def unreplicate(tree, mesh):
    """A host copy of ``tree`` as uncommitted arrays (unchanged for None), for rollouts and callers: a
    jitted rollout spread over another set of devices (``rollout.batched``) rejects arrays committed to
    the training mesh, and one given replicated arrays would run on every device of it."""
    if mesh is None:
        return tree
    return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), tree)


def jit_on(fn, mesh):
    """``jax.jit(fn)``; with a mesh, every input and output replicated on it."""
    if mesh is None:
        return jax.jit(fn)
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    return jax.jit(fn, in_shardings=replicated, out_shardings=replicated)
