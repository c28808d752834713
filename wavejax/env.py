"""The process's setup for JAX: XLA's CPU flags and host devices (set before jax is imported), the persistent
compilation cache, and a quiet MJX import. ``import wavejax`` calls :func:`configure`; a script or notebook
that imported jax first gets a loud warning instead, since the flags can no longer take effect and MJX on a
CPU then runs many times slower."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import sys
import warnings
from pathlib import Path

# MJX under vmap on CPU degrades by orders of magnitude with XLA's fusion emitters (docs/performance.md).
CPU_XLA_FLAGS = "--xla_cpu_use_fusion_emitters=false"
#: number of XLA host devices on CPU; ``rollout.batched`` spreads its chunks over them
CPU_DEVICES_ENV = "WAVEJAX_CPU_DEVICES"
#: the persistent compilation cache's folder (default ``~/.cache/wavejax/jax``); ``0`` turns it off
CACHE_ENV = "WAVEJAX_CACHE"


def cpu_devices() -> int:
    """XLA host devices to make on CPU: ``$WAVEJAX_CPU_DEVICES`` if set, else one per core."""
    text = os.environ.get(CPU_DEVICES_ENV)
    if text is None:
        return os.cpu_count() or 1
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{CPU_DEVICES_ENV} = {text!r} is not an integer") from None
    if value < 1:
        raise ValueError(f"{CPU_DEVICES_ENV} = {value}; must be >= 1")
    return value


def set_xla_flags(devices: int | None = None) -> bool:
    """Add the CPU flags MJX needs to XLA_FLAGS; returns whether they are in force.

    On CPU this also splits the host into ``devices`` XLA devices (default :func:`cpu_devices`), over which
    ``rollout.batched`` spreads a batch: one XLA CPU device runs a vmapped step on about one core. A device
    count or fusion flag already in XLA_FLAGS is left alone. Skipped where a CUDA plugin is installed: the
    flags are not needed there, and the XLA of a GPU machine (jaxlib 0.11.2) rejects the fusion flag, fatally.
    Where jax was imported already it is too late: a loud RuntimeWarning says so, unless the flags are there.
    """
    if any(importlib.util.find_spec(f"jax_cuda{v}_plugin") for v in (12, 13)):  # a CUDA plugin is installed
        return True
    flags = os.environ.get("XLA_FLAGS", "")
    if "jax" in sys.modules:
        if "xla_cpu_use_fusion_emitters" in flags:
            return True
        warnings.warn(f"jax was imported before wavejax, so XLA_FLAGS lacks {CPU_XLA_FLAGS} and MJX on a CPU will "
                      "run many times slower: import wavejax before jax (or set XLA_FLAGS yourself)",
                      RuntimeWarning, stacklevel=3)
        print(f"wavejax: WARNING: jax was imported before wavejax; MJX on a CPU will run many times slower "
              f"(import wavejax first, or set XLA_FLAGS={CPU_XLA_FLAGS})", file=sys.stderr)
        return False
    if "xla_cpu_use_fusion_emitters" not in flags:
        flags = flags + " " + CPU_XLA_FLAGS
    if "xla_force_host_platform_device_count" not in flags:
        n = cpu_devices() if devices is None else devices
        if n > 1:
            flags = flags + f" --xla_force_host_platform_device_count={n}"
    os.environ["XLA_FLAGS"] = flags.strip()
    return True


def enable_cache(path=None) -> Path | None:
    """Turn on JAX's persistent compilation cache (``$WAVEJAX_CACHE``, else ``~/.cache/wavejax/jax``), so a
    second process with the same configuration loads its programs instead of compiling them; ``0`` in
    the variable (or ``path=False``) leaves it off. Returns the folder, or None."""
    import jax

    text = os.environ.get(CACHE_ENV, "") if path is None else path
    if text is False or str(text) == "0":
        return None
    folder = Path(text) if text else Path.home() / ".cache" / "wavejax" / "jax"
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return folder


def quiet_mjx_import() -> None:
    """Import ``mujoco.mjx`` without its "Failed to import warp" lines (MJX's optional GPU backend, which
    this project does not use); anything else it prints is passed on."""
    if "mujoco.mjx" in sys.modules:
        return
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        importlib.import_module("mujoco.mjx")  # for its side effect: loaded, quietly
    rest = [line for line in buf.getvalue().splitlines()
            if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp"))]
    if rest:
        print("\n".join(rest))


def configure() -> bool:
    """What ``import wavejax`` does: :func:`set_xla_flags`, then :func:`quiet_mjx_import`."""
    ok = set_xla_flags()
    quiet_mjx_import()
    return ok
