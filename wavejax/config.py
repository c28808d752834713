"""Training configuration: what is learned, how, and the checkpoint it is stored in.

A checkpoint stores ``run_config(tcfg, pcfg)``, the two configs as plain dicts, so it alone rebuilds its
model (:func:`load_policy`). Checkpoints of an older schema are upgraded on load by
``checkpoint.migrate``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from wavejax import checkpoint, tasks
from wavejax.policy import PolicyConfig


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Attributes:
      task, arch: what to learn.
      dataset: folder written by ``wavejax collect``.
      out: run folder for checkpoints.
      epochs: the most epochs to run; batch: examples per step (:func:`examples`: windows, or whole
        demonstrations for the stream attention); passes: passes over the training examples per epoch
        (docs/spec.md §6: about 3).
      lr_max, lr_min, period_epochs: cosine annealing with warm restarts.
      weight_decay, clip_norm: AdamW.
      eval_every: epochs between checkpoints and rollouts; eval_envs: fresh environments per rollout
        evaluation (0: checkpoint only); success_threshold: stop once rollouts reach it (None: the task's,
        ``tasks.REGISTRY``: 0.9 for Lift and Door, 0.5 for Wipe).
      val_fraction: demonstrations held out; seed: everything random derives from it.
      split_seed: seeds the train/validation split instead of ``seed`` (a hyperparameter scan shares
        one split between members of different seeds); None: ``seed``.
      observe_force: the ablation that adds the interaction force to the observation.
      observe_gripper: the ablation that adds the finger positions (off, as in the paper: see
        :func:`wavejax.policy.obs_keys_for`).
      devices: local devices each step's batch is split over (data parallelism; see :func:`data_devices`).
        0: as many as possible: the most local devices, up to all, that divide ``batch``; 1: one device,
        no sharding. Results do not depend on it beyond float reduction order, so a run may resume on
        another count.
      max_seconds: wall-clock budget for this call of :func:`train` (0: none). The epoch that runs past it
        is treated as the last one: it evaluates, checkpoints and stops (``stopped_on_time`` in the summary).
        A time-limited run is not reproducible epoch for epoch; resume it to continue.
      length_buckets: for the stream attention, how many groups of similar length the demonstrations are
        split into (:func:`epoch_plan`). Each step draws its batch from one group and pads it to that group's
        longest, rather than every batch to the longest of all; 1: one group (as before this existed).
      physics: constraint-solver overrides of the task's scene for the training rollouts, as
        ``key=value,...`` (:func:`wavejax.tasks.parse_physics`, e.g. ``iterations=4,ls_iterations=4``);
        empty: those the dataset was collected with (its manifest's ``physics``). Training records the
        resolved value, and evaluating the checkpoint uses it unless told otherwise.
    """

    task: str = "lift"
    arch: str = "WA"
    dataset: str = "data/lift"
    out: str = "runs/lift"
    epochs: int = 1000
    batch: int = 300
    passes: float = 3.0
    lr_max: float = 1e-4
    lr_min: float = 1e-5
    period_epochs: int = 100
    weight_decay: float = 0.01
    clip_norm: float = 1.0
    eval_every: int = 50
    eval_envs: int = 10
    success_threshold: float | None = None
    val_fraction: float = 0.1
    seed: int = 0
    observe_force: bool = False
    observe_gripper: bool = False
    max_seconds: float = 0.0
    split_seed: int | None = None
    devices: int = 0
    physics: str = ""
    length_buckets: int = 1

    def __post_init__(self):
        if self.physics:
            try:
                tasks.parse_physics(self.physics)
            except ValueError as e:
                raise ValueError(f"TrainConfig.physics = {self.physics!r}: {e}") from None
        for name in ("epochs", "batch", "eval_every", "period_epochs", "length_buckets"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} = {getattr(self, name)}; must be >= 1")
        if not self.max_seconds >= 0:
            raise ValueError(f"TrainConfig.max_seconds = {self.max_seconds}; must be >= 0 (0: no limit)")
        if not self.passes > 0:
            raise ValueError(f"TrainConfig.passes = {self.passes}; must be > 0")
        if not 0 < self.lr_min <= self.lr_max:
            raise ValueError(f"TrainConfig.lr_min = {self.lr_min}, lr_max = {self.lr_max}; need 0 < min <= max")
        if self.success_threshold is not None and not 0.0 <= self.success_threshold <= 1.0:
            raise ValueError(f"TrainConfig.success_threshold = {self.success_threshold}; allowed [0, 1] (None: the "
                             "task's)")
        if self.eval_envs < 0:
            raise ValueError(f"TrainConfig.eval_envs = {self.eval_envs}; must be >= 0")
        if self.devices < 0:
            raise ValueError(f"TrainConfig.devices = {self.devices}; must be >= 0 (0: all that divide batch)")
        if self.devices and self.batch % self.devices:
            raise ValueError(f"TrainConfig.batch = {self.batch} is not divisible by TrainConfig.devices = "
                             f"{self.devices}: every device takes an equal share of the batch")


def parse_overrides(cls, base, pairs, option: str) -> dict:
    """``FIELD=VALUE`` pairs (command-line overrides of the frozen config ``base`` of class ``cls``) as the
    changes they make, each value parsed by the field's current type; a bad pair is a ValueError naming
    ``option``, the field and the value."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    changes = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ValueError(f"{option} {pair!r}: expected FIELD=VALUE")
        name, text = pair.split("=", 1)
        if name not in fields:
            raise ValueError(f"{option} {name}: unknown field of {cls.__name__}; fields: {sorted(fields)}")
        current = getattr(base, name)
        try:
            if isinstance(current, bool):
                value = {"true": True, "false": False, "1": True, "0": False}[text.lower()]
            elif isinstance(current, int):
                value = int(text)
            elif isinstance(current, float):
                value = float(text)
            elif current is None:  # an optional number
                value = None if text.lower() == "none" else float(text) if "." in text or "e" in text else int(text)
            else:
                value = text
        except (KeyError, ValueError):
            raise ValueError(f"{option} {name}={text!r}: not a valid {type(current).__name__}") from None
        changes[name] = value
    return changes


def override(cls, base, pairs, option: str):
    """``base`` with the ``FIELD=VALUE`` pairs applied (:func:`parse_overrides`)."""
    return dataclasses.replace(base, **parse_overrides(cls, base, pairs, option))


def run_config(tcfg: TrainConfig, pcfg: PolicyConfig) -> dict:
    """What a checkpoint stores of its configs: every field of both."""
    return {"train": dataclasses.asdict(tcfg), "policy": dataclasses.asdict(pcfg)}


def from_run_config(config: dict) -> tuple[TrainConfig, PolicyConfig]:
    """The configs back from :func:`run_config`'s dict (of a checkpoint at the current schema); a field
    this code does not know is a ValueError naming it."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}, {f.name for f in dataclasses.fields(PolicyConfig)}
    for part, names in zip(("train", "policy"), known):
        extra = sorted(set(config[part]) - names)
        if extra:
            raise ValueError(f"checkpoint config {part}{extra}: unknown fields (a newer wavejax wrote it?)")
    p = dict(config["policy"])
    p["obs_keys"] = tuple(p["obs_keys"])
    return TrainConfig(**config["train"]), PolicyConfig(**p)


def load_policy(path):
    """(TrainConfig, PolicyConfig, params) of a checkpoint; rebuilds the model from the checkpoint alone."""
    ckpt = checkpoint.load(path)
    tcfg, pcfg = from_run_config(ckpt["config"])
    return tcfg, pcfg, jax.tree.map(jnp.asarray, ckpt["params"])
