"""msgpack checkpoints: round trip to identical actions, and clear errors for every kind of bad file."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import checkpoint, optim, policy
from wavejax.policy import PolicyConfig

CFG = PolicyConfig(arch="MA", obs_keys=("x",), layers=1, heads=2, embed=8, hidden=16, context=4)


@pytest.fixture()
def saved(tmp_path):
    params = policy.init(CFG, jax.random.key(0), 3)
    opt = optim.init(params)
    config = {"policy": dataclasses.asdict(CFG)}
    path = checkpoint.save(tmp_path / "a.ckpt", config=config, params=params,
                           opt_state={"step": opt.step, "mu": opt.mu, "nu": opt.nu}, dataset="abc",
                           metadata={"epoch": 3})
    return path, params, config


def test_round_trip_gives_identical_actions(saved):
    path, params, config = saved
    ck = checkpoint.load(path, expect_config=config)
    loaded = jax.tree.map(jnp.asarray, ck["params"])
    obs = jax.random.normal(jax.random.key(1), (4, 3))
    mask = jnp.ones(4, bool)
    np.testing.assert_array_equal(policy.act(CFG, loaded, obs, mask), policy.act(CFG, params, obs, mask))
    assert ck["dataset"] == "abc" and ck["metadata"]["epoch"] == 3 and int(ck["opt_state"]["step"]) == 0
    assert PolicyConfig(**dict(ck["config"]["policy"], obs_keys=tuple(ck["config"]["policy"]["obs_keys"]))) == CFG
    assert not list(path.parent.glob("*.tmp"))


def test_bad_files_give_clear_errors(saved, tmp_path):
    path, _, config = saved
    blob = path.read_bytes()
    with pytest.raises(checkpoint.CheckpointError, match="no such file"):
        checkpoint.load(tmp_path / "missing.ckpt")
    bad = tmp_path / "trunc.ckpt"
    bad.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(checkpoint.CheckpointError, match="truncated or corrupted"):
        checkpoint.load(bad)
    bad.write_bytes(b"\x93\x01\x02\x03")
    with pytest.raises(checkpoint.CheckpointError, match="not a wavejax checkpoint"):
        checkpoint.load(bad)
    import msgpack
    raw = msgpack.unpackb(blob, raw=False)
    bad.write_bytes(msgpack.packb(dict(raw, schema_version=7), use_bin_type=True))
    with pytest.raises(checkpoint.CheckpointError, match="schema_version = 7"):
        checkpoint.load(bad)
    other = {"policy": dict(config["policy"], embed=16)}
    with pytest.raises(checkpoint.CheckpointError, match="config mismatch: policy.embed: expected 16"):
        checkpoint.load(path, expect_config=other)
