"""Demonstration datasets on disk (collected by ``wavejax.collect``) and the training examples cut from them.

A dataset is a folder of ``demos.npz`` (arrays padded to the longest demo, with ``length``) and ``manifest.json``
(how the demos were collected, and the sha256 of ``demos.npz``), each written to a temporary file and renamed,
the manifest last: a reader sees the old dataset or the new one, never half of one.

Arrays, for N demos of at most T steps at 20 Hz:
  ``obs/<key>`` (N, T, ...) the observation the operator acted on;
  ``u``, ``v``, ``xd_r``, ``xd_e`` (N, T, 6) means over each step's 25 ticks: the wave that reached the
  robot (WA label), its reflection, the executed reference twist (MA label) and the end-effector twist;
  ``u_ticks`` (N, T, 25, 6) the per-tick waves, for exact replay; ``gripper`` (N, T) gripper command;
  ``length`` (N,), ``key`` (N, 2) uint32 episode key data, ``episode`` (N,) episode index.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import architectures, io as wio

SCHEMA_VERSION = 1
PER_DEMO = ("length", "key", "episode")  # arrays without a time axis


class DatasetError(ValueError):
    """A dataset that cannot be read as it is: the message names the file and what is wrong."""


def save(directory, arrays: dict, manifest: dict) -> Path:
    """Write a dataset atomically. ``arrays`` maps names (``obs/<key>`` for observations) to numpy arrays."""
    directory = Path(directory)
    npz = directory / "demos.npz"
    wio.atomic_write(npz, lambda f: np.savez_compressed(f, **arrays))  # zero-padded episodes compress well
    manifest = dict(manifest, schema_version=SCHEMA_VERSION, sha256=wio.sha256(npz),
                    arrays={k: [list(v.shape), str(v.dtype)] for k, v in arrays.items()})
    wio.atomic_write(directory / "manifest.json",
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
    if wio.sha256(npz) != manifest.get("sha256"):
        raise DatasetError(f"dataset {directory}: demos.npz does not match its manifest (sha256 differs): "
                           "truncated, corrupted or replaced")
    try:
        with np.load(npz) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise DatasetError(f"dataset {directory}: demos.npz cannot be read ({e})") from None
    return arrays, manifest


# --- training windows -------------------------------------------------------------------------------

class Sequences(NamedTuple):
    """Demonstrations flattened for learning, on device."""

    obs: jax.Array      # (N, T, obs_dim) observations in the policy's key order
    act: jax.Array      # (N, T, action_dim) labels: the architecture's channel, then the gripper
    length: jax.Array   # (N,)
    index: jax.Array    # (W, 2) int32 (demo, step) of every real step: one window ends at each


def label_channels(arch: str, has_gripper: bool) -> tuple:
    """``arch``'s label channels: its ``architectures.Architecture.label``, then the gripper where the task has one."""
    return (architectures.get(arch).label,) + (("gripper",) if has_gripper else ())


def sequences(arrays: dict, obs_keys: tuple, arch: str, has_gripper: bool, demos=None) -> Sequences:
    """Build :class:`Sequences` for the demos ``demos`` (all if None)."""
    demos = np.arange(len(arrays["length"])) if demos is None else np.asarray(demos)
    for k in obs_keys:
        if f"obs/{k}" not in arrays:
            raise DatasetError(f"dataset has no observation {k!r}; it has "
                               f"{sorted(n[4:] for n in arrays if n.startswith('obs/'))}; collect it again with "
                               "this wavejax (`wavejax collect`), whose task observes it")
    obs = np.concatenate([arrays[f"obs/{k}"][demos] for k in obs_keys], axis=-1)
    labels = [arrays[ch][demos] for ch in label_channels(arch, has_gripper)]
    act = np.concatenate([v[..., None] if v.ndim == 2 else v for v in labels], -1)  # the gripper (N, T) too
    length = arrays["length"][demos]
    index = np.concatenate([np.stack([np.full(L, i), np.arange(L)], 1) for i, L in enumerate(length)])
    return Sequences(jnp.asarray(obs, jnp.float32), jnp.asarray(act, jnp.float32),
                     jnp.asarray(length, jnp.int32), jnp.asarray(index, jnp.int32))


def window(seq: Sequences, demo, end, context: int):
    """The window of ``context`` steps ending at step ``end`` of ``demo``: (obs (C, obs_dim), act (C, action_dim),
    mask (C,)), positions before the episode's start zeros with mask False; every masked-in position is
    supervised. Jittable and vmappable."""
    t = end - context + 1 + jnp.arange(context)
    mask = t >= 0
    tc = jnp.clip(t, 0, seq.obs.shape[1] - 1)
    return jnp.where(mask[:, None], seq.obs[demo, tc], 0.0), jnp.where(mask[:, None], seq.act[demo, tc], 0.0), mask


def episode(seq: Sequences, demo, length: int | None = None):
    """The first ``length`` steps (None: all T) of ``demo``, zero and masked out after its end, as :func:`window`
    returns them: (obs (length, obs_dim), act (length, action_dim), mask (length,)), what the stream attention
    trains on (``wavejax.policy``). Jittable and vmappable; ``length`` is static."""
    obs, act = seq.obs[demo, :length], seq.act[demo, :length]
    mask = jnp.arange(obs.shape[0]) < seq.length[demo]
    return jnp.where(mask[:, None], obs, 0.0), jnp.where(mask[:, None], act, 0.0), mask


def split_demos(n: int, seed: int, val_fraction: float = 0.1):
    """(train, validation) indices of ``n`` demos, split by demonstration (never by step); at least one
    validation demo when n > 1 and ``val_fraction`` > 0."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction = {val_fraction}; allowed [0, 1)")
    perm = np.random.default_rng(seed).permutation(n)
    n_val = min(max(1, int(round(val_fraction * n))), n - 1) if n > 1 and val_fraction > 0 else 0
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])
