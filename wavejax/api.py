"""The library in a few calls, for notebooks and scripts; the ``wavejax`` command is these with arguments.

::

    import wavejax                                   # before jax: it sets XLA's CPU flags
    wavejax.collect_demos("lift", 64, "data/lift")   # teleoperated demonstrations
    run = wavejax.train_policy("lift", "data/lift", "runs/lift", arch="MA", epochs=10)
    print(wavejax.evaluate_checkpoint(run["checkpoint"], seeds=2, envs=10)["mean"])

Every call takes ``backend`` (docs/gpu.md#backend); a bad argument is a ValueError naming it before any work.
"""

from __future__ import annotations

from typing import Callable

import wavejax.collect as collect_lib
import wavejax.config as config_lib
import wavejax.evaluate as evaluate_lib
import wavejax.io as wio
import wavejax.scan as scan_lib
import wavejax.sweep as sweep_lib
import wavejax.tasks as tasks
import wavejax.train as train_lib
from wavejax.config import TrainConfig
from wavejax.policy import PolicyConfig

load_policy = config_lib.load_policy


def make_task(name: str, arch: str = "WA", backend: str = "auto", **kwargs) -> tasks.Task:
    """A registered task bound to an architecture and a physics backend (``tasks.make``'s keywords:
    ``horizon``, ``loop``, ``controller_config``, ``physics``)."""
    return tasks.make(name, arch=arch, backend=backend, **kwargs)


def collect_demos(task: str, demos: int, out, arch: str = "WA", backend: str = "auto", seed: int = 0,
                  batch: int = 64, chunk: int | None = None, horizon: int | None = None,
                  physics: dict | None = None, force: bool = False, progress: Callable | None = None):
    """Collect ``demos`` teleoperated demonstrations of ``task`` into the dataset folder ``out``
    (``collect.collect_dataset``: returns (manifest, ``collect.CollectStats``)); an existing dataset there is
    refused unless ``force``, before any work."""
    if demos < 1:
        raise ValueError(f"demos = {demos}; must be >= 1")
    path = wio.check_output_dir(out, "out")
    if (path / "manifest.json").exists() and not force:
        raise ValueError(f"out = {str(path)!r} holds a dataset already; pass force=True (--force) to replace it, "
                         "or choose another folder")
    return collect_lib.collect_dataset(out, task, demos, arch=arch, seed=seed, batch=batch, chunk=chunk,
                                       horizon=horizon, progress=progress, physics=physics, backend=backend)


def train_configs(task: str, dataset, out, arch: str = "WA", size: str = "cpu", policy: dict | None = None,
                  physics: dict | None = None, **fields) -> tuple[TrainConfig, PolicyConfig]:
    """(TrainConfig, PolicyConfig) for training ``arch`` on ``task``: the model size preset ``size``
    (``tasks.SIZES``) with ``policy``'s PolicyConfig fields over it, and TrainConfig ``fields`` by name or path."""
    tasks.entry(task)
    tcfg = config_lib.replace(TrainConfig(task=task, arch=arch, out=str(out)), dataset=str(dataset),
                              **fields | ({"physics": tasks.physics_text(physics)} if physics else {}))
    pcfg = PolicyConfig(**{**tasks.model_size(task, size), **(policy or {})})
    return tcfg, pcfg


def train_policy(task: str, dataset, out, arch: str = "WA", size: str = "cpu", backend: str = "auto",
                 resume: bool = True, progress: Callable | None = None, policy: dict | None = None,
                 physics: dict | None = None, **fields) -> dict:
    """Behaviour cloning of ``arch`` on the dataset ``dataset`` into the run folder ``out`` (``train.train``);
    ``fields`` are TrainConfig fields (``epochs``, ``batch``, ``lr_max``, ...). Resumes a run in ``out``."""
    wio.check_output_dir(out, "out")
    tcfg, pcfg = train_configs(task, dataset, out, arch, size, policy, physics, **fields)
    return train_lib.train(tcfg, pcfg, resume=resume, progress=progress, backend=backend)


def evaluate_checkpoint(checkpoint, seeds: int = 10, envs: int = 50, backend: str = "auto",
                        arch: str | None = None, physics: dict | None = None, chunk: int | None = None,
                        json=None, progress: Callable | None = None) -> dict:
    """The protocol (``seeds`` x ``envs`` fixed environments) on a checkpoint, run as its own architecture or as
    ``arch`` (one that learns the same thing: ``architectures.same_training``), with its solver overrides or
    ``physics``; the result is also written to ``json`` if given. ``progress``: see ``evaluate.evaluate``."""
    if json is not None:
        wio.check_output_file(json, "json")
    cfg = evaluate_lib.EvalConfig(seeds=seeds, envs=envs, chunk=chunk)
    tcfg, pcfg, params = config_lib.load_policy(checkpoint)
    physics = tasks.parse_physics(tcfg.evaluation.physics) if physics is None else physics
    task = tasks.make(tcfg.task, arch=arch or tcfg.arch, physics=physics, backend=backend)
    result = evaluate_lib.evaluate(task, pcfg, params, cfg, progress=progress)
    result["checkpoint"] = str(checkpoint)
    result["physics"] = tasks.physics_text(physics)
    if json is not None:
        wio.write_json(json, result)
    return result


def sweep_checkpoints(checkpoints: list, axes: tuple = (), seeds: int = 10, envs: int = 50,
                      backend: str = "auto", chunk: int | None = None, horizon: int | None = None,
                      progress: Callable | None = None) -> dict:
    """Evaluate checkpoints over the grid of ``axes`` (``((name, values), ...)``: ``sweep.SweepConfig``)."""
    cfg = sweep_lib.SweepConfig(axes=tuple(axes), seeds=seeds, envs=envs, chunk=chunk, horizon=horizon)
    return sweep_lib.sweep_checkpoints(list(checkpoints), cfg, progress=progress, backend=backend)


def scan_hyperparameters(task: str, dataset, out, members: list[dict], arch: str = "WA", size: str = "cpu",
                         backend: str = "auto", eval_cfg=None, progress: Callable | None = None,
                         policy: dict | None = None, **fields) -> dict:
    """Train ``members`` (dicts over ``scan.SCAN_FIELDS``) at once and evaluate each (``scan.scan``)."""
    tcfg, pcfg = train_configs(task, dataset, out, arch, size, policy, **fields)
    return scan_lib.scan(tcfg, pcfg, members, eval_cfg=eval_cfg, progress=progress, backend=backend)
