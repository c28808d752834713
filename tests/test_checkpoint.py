"""msgpack checkpoints: round trip to identical actions, and clear errors for every kind of bad file."""

import dataclasses
from pathlib import Path

import jax
import msgpack
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import checkpoint, config, optim, policy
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
    raw = msgpack.unpackb(blob, raw=False)
    bad.write_bytes(msgpack.packb(dict(raw, schema_version=7), use_bin_type=True))
    with pytest.raises(checkpoint.CheckpointError, match="schema_version = 7"):
        checkpoint.load(bad)
    other = {"policy": dict(config["policy"], embed=16)}
    with pytest.raises(checkpoint.CheckpointError, match="config mismatch: policy.embed: expected 16"):
        checkpoint.load(path, expect_config=other)


FIXTURES = Path(__file__).parent / "fixtures"
FIXTURE = FIXTURES / "schema2.ckpt"


def _arrays(x, prefix=""):
    """``{path: array}`` of a tree of arrays, or of one as msgpack stores it (decoded here, not by ``checkpoint``)."""
    if isinstance(x, dict) and x.get("__nd__"):
        return {prefix: np.frombuffer(x["data"], np.dtype(x["dtype"])).reshape(x["shape"])}
    if not isinstance(x, dict):
        return {prefix: np.asarray(x)}
    return {k: v for key, sub in x.items() for k, v in _arrays(sub, f"{prefix}/{key}").items()}


def _acts(pcfg, params):
    obs = jax.random.normal(jax.random.key(1), (pcfg.context, params["norm"]["obs_mean"].shape[0]))
    return np.isfinite(np.asarray(policy.act(pcfg, params, obs, jnp.ones(pcfg.context, bool)))).all()


def test_a_schema_2_checkpoint_loads_through_its_migrations():
    """A checkpoint the schema-2 code wrote (committed as tests/fixtures/schema2.ckpt; that code left out
    config fields at the values they had before they existed) reads at the current schema through both
    migrations, those fields put back and the train config nested, rebuilds its model, and acts."""
    raw = msgpack.unpackb(FIXTURE.read_bytes(), raw=False)
    assert raw["schema_version"] == 2 and "attention" not in raw["config"]["policy"]
    assert not {"split_seed", "physics", "length_buckets"} & set(raw["config"]["train"])
    ck = checkpoint.load(FIXTURE)
    assert ck["schema_version"] == checkpoint.SCHEMA_VERSION == 4
    assert ck["config"]["policy"]["attention"] == "window"
    train = ck["config"]["train"]
    assert (train["data"]["split_seed"], train["evaluation"]["physics"],
            train["data"]["length_buckets"]) == (None, "", 1)
    tcfg, pcfg, params = config.load_policy(FIXTURE)
    assert (tcfg.task, tcfg.arch, pcfg.embed, pcfg.attention) == ("lift", "MA", 8, "window")
    assert (tcfg.schedule.batch, tcfg.evaluation.success_threshold, tcfg.optim) == (4, 0.9, optim.AdamWConfig())
    assert _acts(pcfg, params)
    # and the current schema writes every field: nothing to migrate
    assert checkpoint.migrate(ck) is ck


def test_a_schema_3_checkpoint_loads_nested_by_concern():
    """A checkpoint the schema-3 code wrote (443cd7a; tests/fixtures/schema3.ckpt, its train config flat)
    reads as the configs that code was given, each field in its part, and the params it stored."""
    raw = msgpack.unpackb((FIXTURES / "schema3.ckpt").read_bytes(), raw=False)
    assert raw["schema_version"] == 3 and raw["config"]["train"]["weight_decay"] == 0.05
    tcfg, pcfg, params = config.load_policy(FIXTURES / "schema3.ckpt")
    assert tcfg == config.TrainConfig(
        task="lift", arch="WA", out="runs/fixture3", seed=1,
        data=config.DataConfig(dataset="data/lift", split_seed=7),
        optim=optim.AdamWConfig(weight_decay=0.05, clip_norm=0.5),
        schedule=config.ScheduleConfig(epochs=2, batch=4, lr_max=3e-4, lr_min=3e-5, devices=1),
        evaluation=config.TrainEvalConfig(eval_envs=0, physics="iterations=4,ls_iterations=4"))
    assert pcfg == PolicyConfig(arch="WA", obs_keys=("ee_pos", "cube_pos", "prev_u"), action_dim=7, layers=1,
                                heads=2, embed=8, context=2, hidden=8, dropout=0.0, attention="stream")
    stored, loaded = _arrays(raw["params"]), _arrays(params)
    assert stored.keys() == loaded.keys() and all(np.array_equal(stored[k], loaded[k]) for k in stored)
    assert _acts(pcfg, params)
    # and it is the checkpoint the current code writes of those configs
    assert checkpoint.config_diff(checkpoint.load(FIXTURES / "schema3.ckpt")["config"],
                                  config.run_config(tcfg, pcfg)) == []


def test_the_migration_chain_reaches_the_current_schema():
    assert sorted(checkpoint.MIGRATIONS) == list(range(2, checkpoint.SCHEMA_VERSION))
