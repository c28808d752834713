"""msgpack checkpoints, the only model files: one map ``{"format": "wavejax-checkpoint", "schema_version",
"config", "params", "opt_state", "dataset": fingerprint, "metadata"}``, arrays in it as ``{"__nd__": true,
"dtype", "shape", "data": bytes}``. Written to a temporary file and renamed, so a crash leaves the previous
checkpoint intact; one of an older schema is upgraded as it is read (:func:`migrate`).
"""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np

from wavejax import io as wio

FORMAT = "wavejax-checkpoint"
#: 2: the policy's norm holds act_base; 3: the config holds every field; 4: the train config is nested by concern
SCHEMA_VERSION = 4


def _v2_to_v3(ckpt: dict) -> dict:
    """Schema 2 left out config fields at the values they had before they existed: put them back."""
    config = {"train": dict(ckpt["config"]["train"]), "policy": dict(ckpt["config"]["policy"])}
    for part, field, value in (("train", "split_seed", None), ("train", "physics", ""),
                               ("train", "length_buckets", 1), ("policy", "attention", "window")):
        config[part].setdefault(field, value)
    return dict(ckpt, config=config, schema_version=3)


def _v3_to_v4(ckpt: dict) -> dict:
    """Schema 3 held the train config flat, and AdamW's betas and eps were constants: nest it by concern (task,
    arch, out and seed stay at the top), with them at their values."""
    train = {"b1": 0.9, "b2": 0.999, "eps": 1e-8, **ckpt["config"]["train"]}
    parts = {"data": ("dataset", "val_fraction", "split_seed", "observe_force", "observe_gripper", "length_buckets"),
             "optim": ("b1", "b2", "eps", "weight_decay", "clip_norm"),
             "schedule": ("epochs", "batch", "passes", "lr_max", "lr_min", "period_epochs", "max_seconds", "devices"),
             "evaluation": ("eval_every", "eval_envs", "success_threshold", "physics")}
    nested = {part: {name: train.pop(name) for name in names} for part, names in parts.items()}
    return dict(ckpt, config=dict(ckpt["config"], train=train | nested), schema_version=4)


#: schema version -> the upgrade of a checkpoint of that version to the next
MIGRATIONS = {2: _v2_to_v3, 3: _v3_to_v4}


def migrate(ckpt: dict) -> dict:
    """A checkpoint read at any schema that :data:`MIGRATIONS` chains up to :data:`SCHEMA_VERSION`."""
    while ckpt["schema_version"] != SCHEMA_VERSION:
        ckpt = MIGRATIONS[ckpt["schema_version"]](ckpt)
    return ckpt


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: the message names the file and the problem."""


def _pack(x):
    if isinstance(x, dict):
        return {str(k): _pack(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_pack(v) for v in x]
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        a = np.asarray(x)
        return {"__nd__": True, "dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def _unpack(x):
    if isinstance(x, dict):
        if x.get("__nd__"):
            return np.frombuffer(x["data"], dtype=np.dtype(x["dtype"])).reshape(x["shape"]).copy()
        return {k: _unpack(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_unpack(v) for v in x]
    return x


def save(path, *, config: dict, params, opt_state: dict | None = None, dataset: str = "",
         metadata: dict | None = None) -> Path:
    """Write a checkpoint atomically. ``params`` and ``opt_state`` are nested dicts of arrays."""
    path = Path(path)
    blob = msgpack.packb(_pack({"format": FORMAT, "schema_version": SCHEMA_VERSION, "config": config,
                                "params": params, "opt_state": opt_state or {}, "dataset": dataset,
                                "metadata": metadata or {}}), use_bin_type=True)
    wio.atomic_write(path, lambda f: f.write(blob))
    return path


def load(path, expect_config: dict | None = None, ignore: tuple = ()) -> dict:
    """Read a checkpoint. ``expect_config``, if given, must equal the stored config, except for the
    dotted field names in ``ignore`` (e.g. ``"train.epochs"``, which a resumed run may extend).

    Raises:
      CheckpointError: missing, truncated or corrupted file, another format or schema version, or a
        config mismatch (the differing fields are named).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        raw = msgpack.unpackb(path.read_bytes(), raw=False, strict_map_key=False)
    except (msgpack.exceptions.ExtraData, msgpack.exceptions.UnpackException, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: truncated or corrupted ({type(e).__name__}: {e})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path}: not a wavejax checkpoint")
    version = raw.get("schema_version")
    if version != SCHEMA_VERSION and version not in MIGRATIONS:
        raise CheckpointError(f"checkpoint {path}: schema_version = {version!r}; this wavejax reads versions "
                              f"{sorted(MIGRATIONS) + [SCHEMA_VERSION]}")
    try:
        ckpt = migrate(_unpack(raw))
    except (KeyError, ValueError, TypeError, AttributeError) as e:
        raise CheckpointError(f"checkpoint {path}: corrupted ({type(e).__name__}: {e})") from None
    if expect_config is not None:
        diff = [d for d in config_diff(expect_config, ckpt["config"]) if d.split(":")[0] not in ignore]
        if diff:
            raise CheckpointError(f"checkpoint {path}: config mismatch: {'; '.join(diff)}")
    return ckpt


def config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Human-readable differences between two config dicts (lists and tuples compare equal)."""
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k, "<missing>"), b.get(k, "<missing>")
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_diff(va, vb, f"{prefix}{k}.")
        elif (list(va) if isinstance(va, (list, tuple)) else va) != (list(vb) if isinstance(vb, (list, tuple)) else vb):
            out.append(f"{prefix}{k}: expected {va!r}, checkpoint has {vb!r}")
    return out
