"""Datasets: training windows, the split by demonstration, the length groups of the stream attention, and
teleoperated demonstrations saved and loaded, with an error naming the fault for each kind of bad file."""

import itertools
import json

import jax
import numpy as np
import pytest

from wavejax import collect, data, train


def test_windows_pad_before_the_start(synthetic):
    arrays, _ = data.load(synthetic)
    keys = ("ee_pos",)
    seq = data.sequences(arrays, keys, "WA", True)
    obs, act, mask = data.window(seq, 2, 1, 5)
    np.testing.assert_array_equal(mask, [False, False, False, True, True])
    np.testing.assert_array_equal(obs[3:], arrays["obs/ee_pos"][2, :2])
    np.testing.assert_array_equal(obs[:3], 0.0)
    np.testing.assert_array_equal(act[3:, :6], arrays["u"][2, :2])
    np.testing.assert_array_equal(act[3:, 6], arrays["gripper"][2, :2])
    assert seq.index.shape[0] == arrays["length"].sum()
    ma = data.sequences(arrays, keys, "MA", True)
    np.testing.assert_array_equal(ma.act[..., :6], arrays["xd_r"])


def test_split_is_by_demonstration():
    tr, va = data.split_demos(20, seed=0)
    assert len(va) == 2 and len(tr) == 18 and not set(tr) & set(va)
    np.testing.assert_array_equal(data.split_demos(20, seed=0)[1], va)


def test_length_groups_pad_least():
    """:func:`train.length_groups` against every assignment of 8 lengths to 3 groups of at least 2."""
    lengths = np.array([9, 3, 14, 3, 7, 11, 5, 12])
    groups = train.length_groups(lengths, 3, 2)
    work = lambda gs: sum(len(g) * lengths[g].max() for g in gs)
    best = min(work([np.flatnonzero(np.array(a) == g) for g in range(3)])
               for a in itertools.product(range(3), repeat=8) if min(np.bincount(a, minlength=3)) >= 2)
    assert work(groups) == best
    assert sorted(np.concatenate(groups).tolist()) == list(range(8))
    assert [lengths[g].max() for g in groups] == sorted(lengths[g].max() for g in groups)
    with pytest.raises(ValueError, match="3 groups of at least 3 need 9 members; there are 8"):
        train.length_groups(lengths, 3, 3)


def test_dataset_round_trip_and_bad_input(tmp_path, collected):
    keys, ts, recs = collected[1]
    keep = np.flatnonzero(np.asarray(ts.success))[:5]
    arrays = collect.demo_arrays(recs, keep)
    arrays["key"] = np.asarray(jax.random.key_data(keys))[keep]
    assert (arrays["length"] >= 1).all() and arrays["u_ticks"].shape[2:] == (25, 6)
    out = data.save(tmp_path / "ds", arrays, {"task": "lift"})
    loaded, manifest = data.load(out)
    assert manifest["task"] == "lift" and manifest["schema_version"] == data.SCHEMA_VERSION
    assert set(loaded) == set(arrays)
    for k in arrays:
        np.testing.assert_array_equal(loaded[k], arrays[k])
    # Each demo ends at its first success.
    last = arrays["obs/cube_pos"][np.arange(len(keep)), arrays["length"] - 1]
    assert (last[:, 2] < 0.84 + 0.01).all()

    with pytest.raises(data.DatasetError, match="missing file manifest.json"):
        data.load(tmp_path / "nowhere")
    npz = out / "demos.npz"
    blob = npz.read_bytes()
    npz.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(data.DatasetError, match="truncated"):
        data.load(out)
    npz.write_bytes(blob)
    m = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text(json.dumps(dict(m, schema_version=99)))
    with pytest.raises(data.DatasetError, match="schema_version = 99"):
        data.load(out)
    (out / "manifest.json").write_text("{not json")
    with pytest.raises(data.DatasetError, match="not valid JSON"):
        data.load(out)
    assert not list(out.glob("*.tmp"))
