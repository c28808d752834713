"""Shared fixtures. XLA's CPU flag for MJX must be set before jax is imported (see README)."""

import os

from wavejax.cli import set_xla_flags

set_xla_flags()

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow; run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def lift_wa():
    from wavejax import tasks

    return tasks.make("lift", arch="WA")


@pytest.fixture(scope="session")
def lift_step(lift_wa):
    return jax.jit(lift_wa.step)


@pytest.fixture(scope="session")
def lift_reset(lift_wa):
    return jax.jit(lift_wa.reset)


BATCH, CHUNK = 50, 25  # teleoperated Lift, shared by the teleop and training tests


@pytest.fixture(scope="session")
def collected(lift_wa):
    """100 seeds of teleoperated Lift, in two batches of 50 through one compiled function:
    (the function, [(keys, final states, records)] * 2)."""
    import jax.numpy as jnp

    from wavejax import data, operators

    p = lift_wa.default_params()
    fn = data.collect_batch_fn(lift_wa, p, operators.make("lift"), CHUNK)
    out = []
    for start in (0, BATCH):
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(start, start + BATCH))
        ts, recs = fn(keys, data.live_scripts(BATCH, lift_wa.horizon))
        out.append((keys, ts, recs))
    return fn, out
