"""Demonstration datasets: collection by wave teleoperation, and atomic save/load.

A dataset is a folder holding ``demos.npz`` (arrays padded to the longest demo, with ``length``) and
``manifest.json`` (schema version, task, controller and operator settings, seeds, counts, and the sha256
of ``demos.npz``). Both are written to a temporary file and renamed, the manifest last, so a reader sees
either the old dataset or the new one, never half of one.

Arrays, for N demos of at most T steps at 20 Hz:
  ``obs/<key>`` (N, T, ...) the observation the operator acted on;
  ``u``, ``v``, ``xd_r``, ``xd_e`` (N, T, 6) means over each step's 25 ticks: the wave that reached the
  robot (WA label), its reflection, the executed reference twist (MA label) and the end-effector twist;
  ``u_ticks`` (N, T, 25, 6) the per-tick waves, for exact replay; ``gripper`` (N, T) gripper command;
  ``length`` (N,), ``key`` (N, 2) uint32 episode key data, ``episode`` (N,) episode index.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import rollout

SCHEMA_VERSION = 1
PER_DEMO = ("length", "key", "episode")  # arrays without a time axis


class DatasetError(ValueError):
    """A dataset that cannot be read as it is: the message names the file and what is wrong."""


@dataclasses.dataclass(frozen=True)
class CollectStats:
    kept: int
    succeeded: int
    attempted: int
    nan: int
    seconds: float

    @property
    def success_rate(self) -> float:
        return self.succeeded / max(self.attempted, 1)


def _atomic_write(path: Path, write: Callable) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save(directory, arrays: dict, manifest: dict) -> Path:
    """Write a dataset atomically. ``arrays`` maps names (``obs/<key>`` for observations) to numpy arrays."""
    directory = Path(directory)
    npz = directory / "demos.npz"
    _atomic_write(npz, lambda f: np.savez_compressed(f, **arrays))  # zero-padded episodes compress well
    manifest = dict(manifest, schema_version=SCHEMA_VERSION, sha256=_sha256(npz),
                    arrays={k: [list(v.shape), str(v.dtype)] for k, v in arrays.items()})
    _atomic_write(directory / "manifest.json",
                  lambda f: f.write(json.dumps(manifest, indent=2, sort_keys=True).encode()))
    return directory


def load(directory) -> tuple[dict, dict]:
    """Read a dataset written by :func:`save`; returns (arrays, manifest).

    Raises:
      DatasetError: the folder or a file is missing, the manifest is not JSON, the schema version is not
        this library's, ``demos.npz`` is truncated or corrupted, or it does not match the manifest.
    """
    directory = Path(directory)
    mpath, npz = directory / "manifest.json", directory / "demos.npz"
    for p in (mpath, npz):
        if not p.is_file():
            raise DatasetError(f"dataset {directory}: missing file {p.name}")
    try:
        manifest = json.loads(mpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"dataset {directory}: manifest.json is not valid JSON ({e})") from None
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise DatasetError(f"dataset {directory}: schema_version = {version!r}; this wavejax reads "
                           f"version {SCHEMA_VERSION}")
    if _sha256(npz) != manifest.get("sha256"):
        raise DatasetError(f"dataset {directory}: demos.npz does not match its manifest (sha256 differs): "
                           "truncated, corrupted or replaced")
    try:
        with np.load(npz) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise DatasetError(f"dataset {directory}: demos.npz cannot be read ({e})") from None
    return arrays, manifest


def collect_batch_fn(task, params, operator, chunk: int):
    """Jitted ``(keys (B,), scripts) -> (final states, records)`` of teleoperated episodes, chunked.

    Pass ``live_scripts(B, task.horizon)`` to collect; pass recorded scripts (``active`` true) to replay
    demonstrations through the same compiled program, which reproduces them bitwise in the same layout.
    """
    actor = rollout.teleop_actor(task, params, operator)
    setup = lambda script: (params, actor, script)  # noqa: E731
    episodes = lambda args: rollout.run_episodes(task, setup, *args)  # noqa: E731
    return jax.jit(lambda keys, scripts: rollout.batched(episodes, (keys, scripts), chunk, per_chunk=True))


def live_scripts(batch: int, horizon: int) -> "rollout.Script":
    """A batch of inactive scripts: the operators act live."""
    return jax.vmap(lambda _: rollout.empty_script(horizon))(jnp.arange(batch))


def replay_scripts(u_ticks, gripper, horizon: int) -> "rollout.Script":
    """Active scripts from recorded (B, T, 25, 6) waves and (B, T) gripper commands, padded to ``horizon``."""
    u_ticks, gripper = np.asarray(u_ticks, np.float32), np.asarray(gripper, np.float32)
    pad = horizon - u_ticks.shape[1]
    if pad < 0:
        raise ValueError(f"recording of {u_ticks.shape[1]} steps is longer than horizon = {horizon}")
    u_ticks = np.pad(u_ticks, [(0, 0), (0, pad), (0, 0), (0, 0)])
    gripper = np.pad(gripper, [(0, 0), (0, pad)], mode="edge")
    return rollout.Script(jnp.asarray(u_ticks), jnp.asarray(gripper), jnp.ones(u_ticks.shape[0], bool))


def demo_arrays(recs: dict, keep: np.ndarray) -> dict:
    """Trim batched records (B, T, ...) to the kept episodes, each up to its first success."""
    success = np.asarray(recs["success"])[keep]
    lengths = np.argmax(success, axis=1) + 1
    T = int(lengths.max()) if len(lengths) else 0
    out = {}
    flat = {("obs/" + k): v for k, v in recs["obs"].items()}
    flat.update({k: recs[k] for k in ("u", "v", "xd_r", "xd_e", "u_ticks", "gripper")})
    for name, v in flat.items():
        v = np.asarray(v)[keep][:, :T]
        mask = (np.arange(T)[None, :] < lengths[:, None]).reshape((-1, T) + (1,) * (v.ndim - 2))
        out[name] = np.where(mask, v, 0).astype(np.float32)
    out["length"] = lengths.astype(np.int32)
    return out


#: where a collection's physics runs: MJX (jitted with the operator; any device), or mujoco C
#: (``wavejax.native``; the operator, master and controller in JAX on the CPU)
BACKENDS = ("mjx", "c")


def c_collect_fn(task, params, operator):
    """``keys (B,) -> (success, nan, records)`` of live teleoperated episodes with the physics in mujoco C
    (``native.Rollouts`` with ``native.teleop_driver``), records as :func:`collect_batch_fn`'s but over the
    steps until the batch's last episode ended. Episode ``i`` gets the reset and the operator's keys that
    MJX's collection gives it from ``keys[i]``; the physics is float64 C, so a demonstration is close to
    MJX's, not equal to it."""
    from wavejax import native

    runner = native.Rollouts(task, params, native.teleop_driver(task, params, operator), record=True)

    def fn(keys):
        r = runner.run(keys, None)
        return r["success"], r["nan"], r["records"]

    return fn


def collect(task, operator, n_demos: int, seed: int = 0, batch: int = 64, chunk: int = 32,
            max_attempts: int | None = None, params=None, progress: Callable | None = None,
            backend: str = "mjx"):
    """Collect ``n_demos`` successful teleoperated demonstrations.

    Episodes run ``batch`` at a time (one compiled function); episode ``i`` uses the key
    ``fold_in(key(seed), i)``. Failed and NaN episodes are discarded. ``backend`` (:data:`BACKENDS`) "c"
    steps the physics in mujoco C (:func:`c_collect_fn`; ``chunk`` is unused).

    Returns:
      (arrays for :func:`save`, :class:`CollectStats`).
    """
    params = params or task.default_params()
    max_attempts = max_attempts or 4 * n_demos + batch
    if backend == "c":
        fn = c_collect_fn(task, params, operator)
    elif backend == "mjx":
        mjx_fn, scripts = collect_batch_fn(task, params, operator, min(chunk, batch)), live_scripts(batch, task.horizon)

        def fn(keys):
            ts, recs = mjx_fn(keys, scripts)
            return np.asarray(ts.success), np.asarray(ts.nan), recs
    else:
        raise ValueError(f"backend = {backend!r}; allowed: {list(BACKENDS)}")
    root = jax.random.key(seed)
    parts, attempted, nan, kept, succeeded = [], 0, 0, 0, 0
    t0 = time.perf_counter()
    while kept < n_demos and attempted < max_attempts:
        idx = np.arange(attempted, attempted + batch)
        keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.asarray(idx))
        success, nans, recs = fn(keys)
        nan += int(nans.sum())
        succeeded += int(success.sum())
        keep = np.flatnonzero(success)[: n_demos - kept]
        if len(keep):
            arr = demo_arrays(recs, keep)
            arr["key"] = np.asarray(jax.random.key_data(keys))[keep]
            arr["episode"] = idx[keep].astype(np.int64)
            parts.append(arr)
        kept += len(keep)
        attempted += batch
        if progress:
            progress(kept, attempted, time.perf_counter() - t0)
    arrays = _concat_padded(parts)
    return arrays, CollectStats(kept=kept, succeeded=succeeded, attempted=attempted, nan=nan, seconds=time.perf_counter() - t0)


def collect_dataset(out, task_name: str, n_demos: int, arch: str = "WA", seed: int = 0, batch: int = 64,
                    chunk: int = 32, horizon: int | None = None, progress: Callable | None = None,
                    physics: dict | None = None, backend: str = "mjx"):
    """Teleoperate ``n_demos`` demonstrations of ``task_name`` through ``arch``'s slave controller and write
    them to the dataset folder ``out`` with their manifest (how, where and how well they were collected;
    ``physics``, the solver overrides of :func:`wavejax.tasks.make`, is recorded there, and training on the
    dataset takes it up; so is ``backend``, where the physics ran, :data:`BACKENDS`).

    Returns (manifest, :class:`CollectStats`); nothing is written if no episode succeeded.
    """
    from wavejax import architectures, operators, tasks

    controller = architectures.get(arch).controller
    if controller not in architectures.WAVE_CONTROLLERS:
        raise ValueError(f"arch = {arch!r} runs {controller!r}, which takes no wave; teleoperate with one whose "
                         f"slave is a wave controller {architectures.WAVE_CONTROLLERS} (MA trains on the WA "
                         "demonstrations)")
    task = tasks.make(task_name, arch=arch, horizon=horizon, physics=physics)
    arrays, stats = collect(task, operators.make(task_name), n_demos, seed=seed, batch=batch, chunk=chunk,
                            progress=progress, backend=backend)
    gains = {k: [float(x) for x in np.ravel(v)] for k, v in task.default_params().gains._asdict().items()}
    manifest = {
        "task": task_name, "seed": seed, "horizon": task.horizon, "batch": batch,
        "controller": controller, "arch": arch, "loop": task.loop, "gains": gains,
        "physics": dict(physics or {}), "backend": backend,
        "kept": stats.kept, "succeeded": stats.succeeded, "attempted": stats.attempted, "nan": stats.nan,
        "seconds": round(stats.seconds, 2), "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "device": str(jax.devices()[0]),
    }
    if stats.kept:
        save(out, arrays, manifest)
        manifest = json.loads((Path(out) / "manifest.json").read_text())
    manifest["mean_length_steps"] = float(arrays["length"].mean()) if stats.kept else 0.0
    return manifest, stats


def _concat_padded(parts: list[dict]) -> dict:
    if not parts:
        return {}
    T = max(p["u"].shape[1] for p in parts)
    out = {}
    for name in parts[0]:
        vals = []
        for p in parts:
            v = p[name]
            if name not in PER_DEMO:
                pad = [(0, 0), (0, T - v.shape[1])] + [(0, 0)] * (v.ndim - 2)
                v = np.pad(v, pad)
            vals.append(v)
        out[name] = np.concatenate(vals, axis=0)
    return out


# --- training windows -------------------------------------------------------------------------------

class Sequences(NamedTuple):
    """Demonstrations flattened for learning, on device."""

    obs: jax.Array      # (N, T, obs_dim) observations in the policy's key order
    act: jax.Array      # (N, T, action_dim) labels: the architecture's channel, then the gripper
    length: jax.Array   # (N,)
    index: jax.Array    # (W, 2) int32 (demo, step) of every real step: one window ends at each


def label_channels(arch: str, has_gripper: bool) -> tuple:
    from wavejax import architectures

    return (architectures.get(arch).label,) + (("gripper",) if has_gripper else ())


def sequences(arrays: dict, obs_keys: tuple, arch: str, has_gripper: bool, demos=None) -> Sequences:
    """Build :class:`Sequences` for the demos ``demos`` (all if None)."""
    demos = np.arange(len(arrays["length"])) if demos is None else np.asarray(demos)
    for k in obs_keys:
        if f"obs/{k}" not in arrays:
            raise DatasetError(f"dataset has no observation {k!r}; it has "
                               f"{sorted(n[4:] for n in arrays if n.startswith('obs/'))}. A dataset collected "
                               "before the task observed it (Lift's cube_yaw_error is from 2026-12-12) must be "
                               "collected again: `wavejax collect`")
    obs = np.concatenate([arrays[f"obs/{k}"][demos] for k in obs_keys], axis=-1)
    labels = []
    for ch in label_channels(arch, has_gripper):
        v = arrays[ch][demos]
        labels.append(v[..., None] if v.ndim == 2 else v)
    length = arrays["length"][demos]
    index = np.concatenate([np.stack([np.full(L, i), np.arange(L)], 1) for i, L in enumerate(length)])
    return Sequences(jnp.asarray(obs, jnp.float32), jnp.asarray(np.concatenate(labels, -1), jnp.float32),
                     jnp.asarray(length, jnp.int32), jnp.asarray(index, jnp.int32))


def window(seq: Sequences, demo, end, context: int):
    """The window of ``context`` steps ending at step ``end`` of ``demo``, padded before the start.

    Returns (obs (C, obs_dim), act (C, action_dim), mask (C,)): positions before the episode's start are
    zeros with mask False; every masked-in position is supervised. Jittable and vmappable.
    """
    t = end - context + 1 + jnp.arange(context)
    mask = t >= 0
    tc = jnp.clip(t, 0, seq.obs.shape[1] - 1)
    obs = jnp.where(mask[:, None], seq.obs[demo, tc], 0.0)
    act = jnp.where(mask[:, None], seq.act[demo, tc], 0.0)
    return obs, act, mask


def episode(seq: Sequences, demo, length: int | None = None):
    """The whole of ``demo``, padded after its end to ``length`` steps (the longest demonstration's, T, if
    None); a ``length`` shorter than the demonstration cuts it there.

    Returns (obs (length, obs_dim), act (length, action_dim), mask (length,)), as :func:`window` does: what
    the stream attention trains on (``wavejax.policy``). Jittable and vmappable; ``length`` is static.
    """
    obs, act = seq.obs[demo, :length], seq.act[demo, :length]
    mask = jnp.arange(obs.shape[0]) < seq.length[demo]
    return jnp.where(mask[:, None], obs, 0.0), jnp.where(mask[:, None], act, 0.0), mask


def training_subset(src, out, task_name: str, archs) -> dict:
    """Copy the dataset ``src`` to ``out`` with only the arrays that training ``archs`` on ``task_name``
    reads (their observations and labels, the gripper command and the per-demo arrays): no ``u_ticks``, so
    the copy cannot be replayed. For moving a dataset where size matters (the device's carry limit).
    Returns the new manifest, which records where it came from."""
    from wavejax import policy, tasks

    arrays, manifest = load(src)
    task = tasks.make(task_name)
    need = {"length"}
    for arch in archs:
        need |= {f"obs/{k}" for k in policy.obs_keys_for(task, arch)} | set(label_channels(arch, task.has_gripper))
    missing = sorted(need - set(arrays))
    if missing:
        raise DatasetError(f"dataset {src}: training {list(archs)} on {task_name!r} needs {missing}, which it lacks")
    keep = need | ({"gripper", *PER_DEMO} & set(arrays))  # and where each demo came from, if recorded
    kept = {k: arrays[k] for k in sorted(keep)}
    meta = {k: v for k, v in manifest.items() if k not in ("sha256", "schema_version", "arrays")}
    meta.update(subset_of=str(src), subset_of_sha256=manifest["sha256"], subset_for=list(archs))
    save(out, kept, meta)
    return json.loads((Path(out) / "manifest.json").read_text())


def split_demos(n: int, seed: int, val_fraction: float = 0.1):
    """A 90/10 split by demonstration (never by step); at least one validation demo when n > 1."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction = {val_fraction}; allowed [0, 1)")
    perm = np.random.default_rng(seed).permutation(n)
    n_val = min(max(1, int(round(val_fraction * n))), n - 1) if n > 1 and val_fraction > 0 else 0
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def fingerprint(directory) -> str:
    """The dataset's identity: the sha256 recorded in its manifest."""
    return json.loads((Path(directory) / "manifest.json").read_text())["sha256"]
