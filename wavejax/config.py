"""Training configuration by concern, and the checkpoint it is stored in (docs/design.md#data-training-checkpoints).

:class:`TrainConfig` names a run and holds one small frozen config per concern; every field has one home and a
unique name, so :func:`replace` and ``--set`` take it by path (``optim.weight_decay``) or by name alone
(``weight_decay``). A checkpoint stores ``run_config(tcfg, pcfg)``: it alone rebuilds its model (:func:`load_policy`).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from wavejax import checkpoint, tasks
from wavejax.optim import AdamWConfig
from wavejax.policy import PolicyConfig


def _require(ok: bool, field: str, why: str) -> None:
    """Unless ``ok``, a ValueError ``TrainConfig.<field> = <why>`` (``why``: the value, then what is wrong)."""
    if not ok:
        raise ValueError(f"TrainConfig.{field} = {why}")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """What is trained on. Attributes:
      dataset: folder written by ``wavejax collect``; val_fraction: demonstrations held out.
      split_seed: seeds the train/validation split (None: ``seed``), so scan members of different seeds can share one.
      observe_force, observe_gripper: ablations adding the interaction force or the finger positions to the
        observation (off, as in the paper: :func:`wavejax.policy.obs_keys_for`).
      length_buckets: groups of similar length the stream attention's batches are drawn from, each padded
        to its group's longest (``train.epoch_plan``); 1: one group."""

    dataset: str = "data/lift"
    val_fraction: float = 0.1
    split_seed: int | None = None
    observe_force: bool = False
    observe_gripper: bool = False
    length_buckets: int = 1

    def __post_init__(self):
        _require(self.length_buckets >= 1, "data.length_buckets", f"{self.length_buckets}; must be >= 1")
        _require(0.0 <= self.val_fraction < 1.0, "data.val_fraction", f"{self.val_fraction}; allowed [0, 1)")


@dataclasses.dataclass(frozen=True)
class ScheduleConfig:
    """How the steps run: how many, how big, how fast, on what (a run may resume with other ``epochs``,
    ``max_seconds`` or ``devices``). Attributes:
      epochs: the most epochs to run; batch: examples per step (``train.examples``: windows, or whole
        demonstrations for the stream attention); passes: passes over them per epoch (docs/spec.md §6: 3).
      lr_max, lr_min, period_epochs: cosine annealing with warm restarts (``optim.cosine_warm_restarts``).
      max_seconds: wall-clock budget of one call of ``train.train`` [s] (0: none); the epoch that runs past
        it is the last: it evaluates, checkpoints and stops (``stopped_on_time``). Resume to continue.
      devices: local devices each step's batch is split over (``train.data_devices``); 0: the most, up to
        all, that divide it; 1: one, unsharded. Results do not depend on it beyond float reduction order."""

    epochs: int = 1000
    batch: int = 300
    passes: float = 3.0
    lr_max: float = 1e-4
    lr_min: float = 1e-5
    period_epochs: int = 100
    max_seconds: float = 0.0
    devices: int = 0

    def __post_init__(self):
        for name in ("epochs", "batch", "period_epochs"):
            _require(getattr(self, name) >= 1, f"schedule.{name}", f"{getattr(self, name)}; must be >= 1")
        _require(self.max_seconds >= 0, "schedule.max_seconds", f"{self.max_seconds}; must be >= 0 (0: no limit)")
        _require(self.passes > 0, "schedule.passes", f"{self.passes}; must be > 0")
        _require(0 < self.lr_min <= self.lr_max, "schedule.lr_min",
                 f"{self.lr_min}, lr_max = {self.lr_max}; need 0 < min <= max")
        _require(self.devices >= 0, "schedule.devices", f"{self.devices}; must be >= 0 (0: all that divide batch)")
        _require(not self.devices or self.batch % self.devices == 0, "schedule.batch", f"{self.batch} is not "
                 f"divisible by devices = {self.devices}: every device takes an equal share of the batch")


@dataclasses.dataclass(frozen=True)
class TrainEvalConfig:
    """The rollout checks during training. Attributes:
      eval_every: epochs between checkpoints and rollouts; eval_envs: fresh environments per rollout check
        (0: checkpoint only); success_threshold: stop once rollouts reach it (None: ``tasks.REGISTRY``'s).
      physics: constraint-solver overrides of the scene, ``key=value,...`` (:func:`wavejax.tasks.parse_physics`);
        empty: the dataset's. Training records the resolved value, which evaluating the checkpoint uses."""

    eval_every: int = 50
    eval_envs: int = 10
    success_threshold: float | None = None
    physics: str = ""

    def __post_init__(self):
        if self.physics:
            try:
                tasks.parse_physics(self.physics)
            except ValueError as e:
                raise ValueError(f"TrainConfig.evaluation.physics = {self.physics!r}: {e}") from None
        _require(self.eval_every >= 1, "evaluation.eval_every", f"{self.eval_every}; must be >= 1")
        _require(self.success_threshold is None or 0.0 <= self.success_threshold <= 1.0,
                 "evaluation.success_threshold", f"{self.success_threshold}; allowed [0, 1] (None: the task's)")
        _require(self.eval_envs >= 0, "evaluation.eval_envs", f"{self.eval_envs}; must be >= 0")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run. Attributes: task, arch: what to learn; out: run folder for checkpoints; seed:
    everything random derives from it; data, optim, schedule, evaluation: the configs of each concern."""

    task: str = "lift"
    arch: str = "WA"
    out: str = "runs/lift"
    seed: int = 0
    data: DataConfig = DataConfig()
    optim: AdamWConfig = AdamWConfig()
    schedule: ScheduleConfig = ScheduleConfig()
    evaluation: TrainEvalConfig = TrainEvalConfig()

    @property
    def split(self) -> int:
        """The seed of the train/validation split: ``data.split_seed``, else ``seed``."""
        return self.seed if self.data.split_seed is None else self.data.split_seed


def leaves(cfg, prefix: str = "") -> dict:
    """``{dotted path: value}`` of every plain field of the frozen config ``cfg``, its parts recursed into."""
    out = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        out |= leaves(value, f"{prefix}{f.name}.") if dataclasses.is_dataclass(value) else {prefix + f.name: value}
    return out


def field_path(cfg, name: str, option: str = "") -> str:
    """The dotted path of the field ``name`` of ``cfg``: ``name`` itself, or the one path that ends in it; an
    unknown name is a ValueError listing the paths (``option``: the command-line option it came by)."""
    paths = leaves(cfg)
    found = [p for p in paths if name in (p, p.rsplit(".", 1)[-1])]
    if len(found) != 1:
        raise ValueError(f"{option + ' ' if option else ''}{name}: unknown field of {type(cfg).__name__}; fields "
                         f"(by path, or by the last name alone): {sorted(paths)}")
    return found[0]


def replace(cfg, **changes):
    """``cfg`` with ``changes`` (fields named as :func:`field_path` takes them), each part built once so that its
    checks see all of its changes together (``lr_min`` and ``lr_max`` raised at once)."""
    tree = dataclasses.asdict(cfg)
    for name, value in changes.items():
        *parts, leaf = field_path(cfg, name).split(".")
        functools.reduce(dict.get, parts, tree)[leaf] = value
    return from_dict(type(cfg), tree, type(cfg).__name__)


def parse_overrides(base, pairs, option: str) -> dict:
    """Command-line ``FIELD=VALUE`` overrides of the frozen config ``base`` (FIELD as :func:`field_path` takes it)
    as ``{path: value}``, each value parsed as the field's current type."""
    values = leaves(base)
    changes = {}
    for pair in pairs or []:
        name, sep, text = pair.partition("=")
        if not sep:
            raise ValueError(f"{option} {pair!r}: expected FIELD=VALUE")
        key = field_path(base, name, option)
        current = values[key]
        try:
            if isinstance(current, bool):
                value = {"true": True, "false": False, "1": True, "0": False}[text.lower()]
            elif current is None:  # an optional number
                value = None if text.lower() == "none" else float(text) if "." in text or "e" in text else int(text)
            else:  # a number as the current value's type; anything else as written
                value = type(current)(text) if isinstance(current, (int, float)) else text
        except (KeyError, ValueError):
            raise ValueError(f"{option} {name}={text!r}: not a valid {type(current).__name__}") from None
        changes[key] = value
    return changes


def override(base, pairs, option: str):
    """``base`` with the ``FIELD=VALUE`` pairs applied (:func:`parse_overrides`)."""
    return replace(base, **parse_overrides(base, pairs, option))


def run_config(tcfg: TrainConfig, pcfg: PolicyConfig) -> dict:
    """What a checkpoint stores of its configs: every field of both, the train config nested by concern."""
    return {"train": dataclasses.asdict(tcfg), "policy": dataclasses.asdict(pcfg)}


def from_dict(cls, d: dict, where: str):
    """The frozen config ``cls`` back from its :func:`dataclasses.asdict` dict (lists as tuples, as
    :func:`run_config` stores them); a field this code does not know is a ValueError naming it at ``where``."""
    fields = {f.name: f.default for f in dataclasses.fields(cls)}
    extra = sorted(set(d) - set(fields))
    if extra:
        raise ValueError(f"{where}{extra}: unknown fields (a newer wavejax wrote it?)")
    return cls(**{k: from_dict(type(fields[k]), v, f"{where}.{k}") if dataclasses.is_dataclass(fields[k])
                  else tuple(v) if isinstance(fields[k], tuple) else v for k, v in d.items()})


def load_policy(path):
    """(TrainConfig, PolicyConfig, params) of a checkpoint; rebuilds the model from the checkpoint alone."""
    ckpt = checkpoint.load(path)
    config = ckpt["config"]
    return (from_dict(TrainConfig, config["train"], f"checkpoint {path} config train"),
            from_dict(PolicyConfig, config["policy"], f"checkpoint {path} config policy"),
            jax.tree.map(jnp.asarray, ckpt["params"]))
