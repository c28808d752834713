"""Demonstrations by wave teleoperation (wavejax.collect): both backends collect the same demonstrations
from the same keys; recorded waves replay bitwise through the program that collected them, on MJX and on
mujoco C, and closely across backends and layouts; a training subset keeps exactly what training reads."""

import jax
import numpy as np
import pytest

from wavejax import collect, data, policy, tasks
from conftest import BATCH, episode_keys

# The small quickstart notebook's collection (4 episodes in two chunks of 2): the replay test uses this layout,
# so it loads the notebook's compiled program from the persistent compilation cache.
SMALL_BATCH, SMALL_CHUNK = 4, 2


@pytest.fixture(scope="module")
def mjx_small(lift_wa):
    """4 teleoperated Lift episodes in MJX (two chunks of 2): (the program, (keys, final states, records))."""
    fn = collect.collect_batch_fn(lift_wa, lift_wa.default_params(), tasks.operator("lift"), SMALL_CHUNK)
    keys = episode_keys(0, SMALL_BATCH)
    ts, recs = fn(keys, collect.live_scripts(SMALL_BATCH, lift_wa.horizon))
    return fn, (keys, ts, jax.tree.map(np.asarray, recs))


def test_the_backends_collect_the_same_demonstrations(collected, mjx_small):
    """Collecting in mujoco C and in MJX gives each episode the same reset and operator keys, so the
    demonstrations are each other's to within the two engines' difference: here the same lengths and
    gripper commands, the hand and cube within 3 mm over the whole demo, the waves within 3% of their
    peak. The recorded labels are the tick-means of the per-tick waves."""
    _, (_, ts, recs) = collected
    _, (_, ts_m, recs_m) = mjx_small
    n = SMALL_BATCH
    assert np.asarray(ts.success)[:n].all() and np.asarray(ts_m.success).all()
    c = collect.demo_arrays(jax.tree.map(lambda x: np.asarray(x)[:n], recs), np.arange(n))
    mjx = collect.demo_arrays(recs_m, np.arange(n))
    np.testing.assert_array_equal(c["length"], mjx["length"])
    np.testing.assert_array_equal(c["gripper"], mjx["gripper"])
    for k in ("obs/ee_pos", "obs/cube_pos"):
        np.testing.assert_allclose(c[k], mjx[k], atol=3e-3, err_msg=k)
    for k in ("u", "v"):
        np.testing.assert_allclose(c[k], mjx[k], atol=0.03 * np.abs(mjx[k]).max(), err_msg=k)
    np.testing.assert_allclose(c["u"], c["u_ticks"].mean(2), atol=1e-5)


def test_replay_reproduces_the_demo_bitwise_in_the_same_layout_and_closely_on_the_other_backend(
        lift_wa, lift_c, collected, mjx_small):
    """Replayed through the program that collected them (only the scripts differ), demonstrations come back
    bitwise, in MJX and in mujoco C. Replayed on the other backend, or in another layout, they still succeed,
    the hand within 2 mm of its recorded path."""
    fn, (keys, ts, recs) = mjx_small
    ts_r, recs_r = fn(keys, collect.replay_scripts(recs["u_ticks"], recs["gripper"], lift_wa.horizon))
    np.testing.assert_array_equal(ts_r.success, ts.success)
    for k in recs["obs"]:
        np.testing.assert_array_equal(recs_r["obs"][k], recs["obs"][k])
    np.testing.assert_array_equal(ts_r.data.qpos, ts.data.qpos)

    fn50, (keys50, ts50, recs50) = collected
    recs50 = jax.tree.map(np.asarray, recs50)
    ts_c, recs_c = fn50(keys50, collect.replay_scripts(recs50["u_ticks"], recs50["gripper"], lift_c.horizon))
    np.testing.assert_array_equal(ts_c.success, ts50.success)
    np.testing.assert_array_equal(np.asarray(recs_c["obs"]["ee_pos"]), recs50["obs"]["ee_pos"])
    np.testing.assert_array_equal(np.asarray(ts_c.data.qpos), np.asarray(ts50.data.qpos))

    # C's demonstrations (the 50-wide layout) replayed 4 at a time in MJX, and MJX's in mujoco C
    i = np.flatnonzero(np.asarray(ts50.success))[:SMALL_BATCH]
    arrays = collect.demo_arrays(jax.tree.map(lambda x: x[i], recs50), np.arange(len(i)))
    arrays["key"] = np.asarray(jax.random.key_data(keys50))[i]
    r = collect.replay(lift_wa, arrays, batch=SMALL_BATCH, fn=fn)
    assert r["succeeded"] == SMALL_BATCH and r["nan"] == 0 and r["max_ee_error"] < 2e-3, r
    arrays = collect.demo_arrays(recs, np.arange(SMALL_BATCH))
    arrays["key"] = np.asarray(jax.random.key_data(keys))
    r = collect.replay(lift_c, arrays, batch=BATCH, fn=fn50)
    assert r["succeeded"] == SMALL_BATCH and r["nan"] == 0 and r["max_ee_error"] < 2e-3, r


def test_a_training_subset_gives_the_same_sequences_and_names_its_source(synthetic, tmp_path):
    """The carried subset holds exactly what training the named architectures reads; anything more it
    lacks is refused by name."""
    full, manifest = data.load(synthetic)
    sub_dir = tmp_path / "sub"
    m = collect.training_subset(synthetic, sub_dir, "lift", ["MA", "WA"])
    sub, _ = data.load(sub_dir)
    assert "u_ticks" not in sub and "xd_e" not in sub and "obs/force" not in sub
    assert m["subset_of_sha256"] == manifest["sha256"] and m["subset_for"] == ["MA", "WA"]
    task = tasks.make("lift")
    for arch in ("MA", "WA"):
        keys = policy.obs_keys_for(task, arch)
        a, b = data.sequences(full, keys, arch, True), data.sequences(sub, keys, arch, True)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    del full["obs/prev_u"]
    lacking = data.save(tmp_path / "lacking", full, {"task": "lift"})
    with pytest.raises(data.DatasetError, match=r"needs \['obs/prev_u'\], which it lacks"):
        collect.training_subset(lacking, tmp_path / "x", "lift", ["WA"])
    collect.training_subset(lacking, tmp_path / "ma", "lift", ["MA"])  # MA does not read it
