"""Demonstrations by wave teleoperation (docs/spec.md §4): a scripted operator moves the master device, and the
waves that reach the robot's slave controller are the labels.

A collection is one compiled program over a batch of episodes (``rollout.run_episodes`` over
``rollout.teleop_actor``) on the task's physics backend, run until enough succeed. The same program replays
recorded demonstrations open loop (:func:`replay`), bitwise on the backend and batch layout that collected them.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import architectures, data, policy, rollout, tasks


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


def collect_batch_fn(task, params, operator, chunk: int):
    """Jitted ``(keys (B,), scripts) -> (final states, records)`` of teleoperated episodes, chunked: given
    ``live_scripts(B, task.horizon)`` it collects, given :func:`replay_scripts` it replays."""
    actor = rollout.teleop_actor(task, params, operator)
    setup = lambda script: (params, actor, script)  # noqa: E731
    episodes = lambda args, sims: rollout.run_episodes(task, setup, *args, sims=sims)  # noqa: E731
    return jax.jit(lambda keys, scripts: rollout.batched(episodes, (keys, scripts), chunk, per_chunk=True,
                                                         backend=task.backend))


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


def collect(task, operator, n_demos: int, seed: int = 0, batch: int = 64, chunk: int | None = None,
            progress: Callable | None = None):
    """Collect ``n_demos`` successful teleoperated demonstrations, ``batch`` episodes per call of one compiled
    function (``chunk`` at once: ``rollout.default_chunk`` if None); episode ``i`` uses the key
    ``fold_in(key(seed), i)``. Failed and NaN episodes are discarded; it gives up after ``4 n_demos + batch``
    attempts. Returns (arrays for ``data.save``, :class:`CollectStats`)."""
    chunk = rollout.default_chunk(task.backend, batch, chunk)
    batch_fn = collect_batch_fn(task, task.default_params(), operator, chunk)
    scripts = live_scripts(batch, task.horizon)
    root = jax.random.key(seed)
    parts, attempted, nan, kept, succeeded = [], 0, 0, 0, 0
    t0 = time.perf_counter()
    while kept < n_demos and attempted < 4 * n_demos + batch:
        idx = np.arange(attempted, attempted + batch)
        keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.asarray(idx))
        ts, recs = batch_fn(keys, scripts)
        success, nans = np.asarray(ts.success), np.asarray(ts.nan)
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
    return _concat_padded(parts), CollectStats(kept=kept, succeeded=succeeded, attempted=attempted, nan=nan,
                                               seconds=time.perf_counter() - t0)


def collect_dataset(out, task_name: str, n_demos: int, arch: str = "WA", seed: int = 0, batch: int = 64,
                    chunk: int | None = None, horizon: int | None = None, progress: Callable | None = None,
                    physics: dict | None = None, backend: str = "auto"):
    """Teleoperate ``n_demos`` demonstrations of ``task_name`` through ``arch``'s slave controller into the
    dataset folder ``out``, with a manifest of how, where and how well they were collected (it records
    ``physics``, the solver overrides of :func:`wavejax.tasks.make`, which training on the dataset takes up).
    Returns (manifest, :class:`CollectStats`); nothing is written if no episode succeeded."""
    controller = architectures.get(arch).controller
    if controller not in architectures.WAVE_CONTROLLERS:
        raise ValueError(f"arch = {arch!r} runs {controller!r}, which takes no wave; teleoperate with one whose "
                         f"slave is a wave controller {architectures.WAVE_CONTROLLERS} (MA trains on the WA "
                         "demonstrations)")
    task = tasks.make(task_name, arch=arch, horizon=horizon, physics=physics, backend=backend)
    arrays, stats = collect(task, tasks.operator(task_name), n_demos, seed=seed, batch=batch, chunk=chunk,
                            progress=progress)
    gains = {k: [float(x) for x in np.ravel(v)] for k, v in task.default_params().gains._asdict().items()}
    manifest = {
        "task": task_name, "seed": seed, "horizon": task.horizon, "batch": batch,
        "controller": controller, "arch": arch, "loop": task.loop, "gains": gains,
        "physics": dict(physics or {}), "backend": task.backend,
        "kept": stats.kept, "succeeded": stats.succeeded, "attempted": stats.attempted, "nan": stats.nan,
        "seconds": round(stats.seconds, 2), "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "device": str(jax.devices()[0]),
    }
    if stats.kept:
        data.save(out, arrays, manifest)
        manifest = json.loads((Path(out) / "manifest.json").read_text())
    manifest["mean_length_steps"] = float(arrays["length"].mean()) if stats.kept else 0.0
    return manifest, stats


def replay(task, arrays: dict, n: int | None = None, batch: int = 64, fn=None) -> dict:
    """Replay the first ``n`` demonstrations of a dataset's ``arrays`` open loop on ``task``: their recorded
    per-tick waves and gripper commands, through ``fn`` (a :func:`collect_batch_fn` for ``batch`` episodes;
    made here if None). Returns ``replayed``, ``succeeded`` (again), ``nan``, ``backend`` and ``max_ee_error``
    [m], the largest distance between the end effector's replayed and recorded positions over every step."""
    n = len(arrays["length"]) if n is None else min(n, len(arrays["length"]))
    if fn is None:
        batch = min(batch, n)
        fn = collect_batch_fn(task, task.default_params(), tasks.operator(task.name),
                              rollout.default_chunk(task.backend, batch))
    keys_all = jax.random.wrap_key_data(jnp.asarray(arrays["key"][:n]))
    succeeded, nan, err = 0, 0, 0.0
    for start in range(0, n, batch):
        idx = np.arange(start, min(start + batch, n))
        pad = np.concatenate([idx, np.full(batch - len(idx), idx[-1])])   # a full batch: one program
        scripts = replay_scripts(arrays["u_ticks"][pad], arrays["gripper"][pad], task.horizon)
        ts, recs = fn(keys_all[pad], scripts)
        m = len(idx)  # the real episodes (the rest pad the batch)
        succeeded += int(np.asarray(recs["success"])[:m].any(1).sum())
        nan += int(np.asarray(ts.nan)[:m].sum())
        got, want = np.asarray(recs["obs"]["ee_pos"])[:m], arrays["obs/ee_pos"][idx]
        for i, L in enumerate(arrays["length"][idx]):
            err = max(err, float(np.linalg.norm(got[i, :L] - want[i, :L], axis=-1).max()))
    return {"replayed": n, "succeeded": succeeded, "nan": nan, "max_ee_error": err, "backend": task.backend}


def _concat_padded(parts: list[dict]) -> dict:
    """The batches' :func:`demo_arrays` as one set, the time axes padded with zeros to the longest."""
    T = max((p["u"].shape[1] for p in parts), default=0)
    pad = lambda v: np.pad(v, [(0, 0), (0, T - v.shape[1])] + [(0, 0)] * (v.ndim - 2))  # noqa: E731
    return {name: np.concatenate([p[name] if name in data.PER_DEMO else pad(p[name]) for p in parts])
            for name in (parts[0] if parts else ())}


def training_subset(src, out, task_name: str, archs) -> dict:
    """Copy the dataset ``src`` to ``out`` with only the arrays that training ``archs`` on ``task_name`` reads
    (observations, labels, gripper command, per-demo arrays), to move it where size matters: no ``u_ticks``, so
    the copy cannot be replayed. Returns the new manifest, which records where it came from."""
    arrays, manifest = data.load(src)
    task = tasks.make(task_name)
    need = {"length"}
    for arch in archs:
        need |= {f"obs/{k}" for k in policy.obs_keys_for(task, arch)} | set(data.label_channels(arch, task.has_gripper))
    missing = sorted(need - set(arrays))
    if missing:
        raise data.DatasetError(f"dataset {src}: training {list(archs)} on {task_name!r} needs {missing}, which it "
                                "lacks")
    keep = need | ({"gripper", *data.PER_DEMO} & set(arrays))  # and where each demo came from, if recorded
    kept = {k: arrays[k] for k in sorted(keep)}
    meta = {k: v for k, v in manifest.items() if k not in ("sha256", "schema_version", "arrays")}
    meta.update(subset_of=str(src), subset_of_sha256=manifest["sha256"], subset_for=list(archs))
    data.save(out, kept, meta)
    return json.loads((Path(out) / "manifest.json").read_text())
