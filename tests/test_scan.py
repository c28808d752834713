"""Hyperparameter scans (wavejax.scan): members trained at once, as one vmapped program, equal the same
members trained one by one; each member's checkpoint rebuilds it alone; what changes shapes cannot be
scanned."""

import dataclasses

import jax
import numpy as np
import pytest

from wavejax import config, scan, train
from conftest import SMALL, train_config


def test_vmapped_scan_equals_separate_runs(synthetic, tmp_path):
    """Two members of different seed, learning rate, weight decay and dropout trained at once equal the
    same two trained one by one with ``train``."""
    # One device: the equality under test is vmap against separate runs; 1 vs 2 devices is test_sharding's,
    # and sharding's reduction order moves a rare Adam step by ~1e-3 relative.
    base = train_config(synthetic, tmp_path, epochs=2, eval_every=2, out=str(tmp_path / "scan"), devices=1)
    pcfg = dataclasses.replace(SMALL, dropout=0.1)
    members = [{"seed": 0}, {"seed": 1, "lr_max": 1e-3, "lr_min": 1e-4, "weight_decay": 0.05, "dropout": 0.2}]
    s = scan.scan(base, pcfg, members)
    assert len(s["members"]) == 2 and len(s["history"]) == 2
    for i, (t, p) in enumerate(scan.scan_members(base, pcfg, members)):
        alone = train.train(config.replace(t, out=str(tmp_path / f"alone{i}")), p, resume=False)
        for a, b in zip(jax.tree.leaves(alone["params"]), jax.tree.leaves(s["params"])):
            np.testing.assert_allclose(b[i], a, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(s["members"][i]["val_loss"], alone["history"][-1]["val_loss"], rtol=1e-4)
        # The member's own checkpoint rebuilds it alone.
        tc, pc, params = config.load_policy(s["members"][i]["checkpoint"])
        assert tc == t and pc.dropout == p.dropout
    assert not np.allclose(s["members"][0]["val_loss"], s["members"][1]["val_loss"])
    with pytest.raises(ValueError, match="cannot be scanned"):
        scan.scan_members(base, pcfg, [{"embed": 64}])



def test_a_failed_sweep_loses_no_members_checkpoint(synthetic, tmp_path, monkeypatch):
    """The members' checkpoints are written before their evaluation sweep runs."""
    def failing(*args, **kwargs):
        raise RuntimeError("the sweep failed")

    monkeypatch.setattr(scan.sweep, "run", failing)
    base = train_config(synthetic, tmp_path, epochs=1, eval_every=1, out=str(tmp_path / "scan"), devices=1)
    with pytest.raises(RuntimeError, match="the sweep failed"):
        scan.scan(base, SMALL, [{"seed": 0}, {"seed": 1}], eval_cfg=scan.sweep.SweepConfig(seeds=1, envs=1))
    for i in range(2):
        tc, _, _ = config.load_policy(tmp_path / "scan" / f"member_{i}" / "last.ckpt")
        assert tc.seed == i
