"""The batch-first loops (``rollout.run_episodes``, ``rollout.run_until_done_batch``) compute exactly what
``vmap`` of the one-environment loops computes, on a toy task whose episodes end at different steps and whose
environments each have their own params (as a sweep's do); and ``batched`` gives the same with ``per_chunk``.
The toy needs no MJX, so this costs seconds; the sweep test's slow tier checks the same equality on Lift."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import rollout


class State(NamedTuple):
    x: jax.Array
    obs: dict
    success: jax.Array
    done: jax.Array
    nan: jax.Array
    t: jax.Array


class Toy(NamedTuple):
    """A random walk that succeeds once it passes 1 and fails once it passes -1, or at step ``stop``."""

    horizon: int = 12

    def reset(self, params, key, sim=0):
        x = 0.3 * jax.random.normal(key, (2,))
        false = jnp.bool_(False)
        return State(x, {"x": x}, false, false, false, jnp.int32(0))


def toy_actor(scale, stop):
    def init(key, bias):
        return jax.random.normal(key, (2,)) * 0.01 + bias

    def step(bias, astate, ts, key):
        del bias  # init's, remembered in the state
        x = ts.x + scale * jax.random.normal(key, (2,)) + astate
        t = ts.t + 1
        success = x[0] > 1.0
        done = success | (x[0] < -1.0) | (t >= stop)
        ticks = {k: jnp.tile(x[:1], (25, 6)) for k in ("u", "v", "xd_r", "xd_e", "command")}
        return State(x, {"x": x}, success, done, jnp.bool_(False), t), astate * 0.9, x[1], ticks

    return rollout.Actor(init, step)


B = 8
KEYS = jax.random.split(jax.random.key(0), B)
XS = (jnp.linspace(0.1, 0.6, B), jnp.array([3, 12, 5, 7, 12, 2, 9, 4]), jnp.linspace(-0.05, 0.05, B))


def setup(x):
    scale, stop, bias = x
    return None, toy_actor(scale, stop), bias


def test_run_until_done_batch_is_vmap_of_run_until_done():
    task = Toy()
    want = jax.vmap(lambda k, x: rollout.run_until_done(task, setup(x)[0], setup(x)[1], k, setup(x)[2]))(KEYS, XS)
    got = rollout.run_until_done_batch(task, setup, KEYS, XS)
    assert len(set(np.asarray(got.t).tolist())) > 3 and np.asarray(got.success).any()  # they end apart
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got)):
        np.testing.assert_array_equal(a, b)
    short = rollout.run_until_done_batch(task, setup, KEYS, XS, horizon=4)
    assert int(np.asarray(short.t).max()) == 4


def test_run_episodes_is_vmap_of_run_episode():
    task = Toy()
    want = jax.vmap(lambda k, x: rollout.run_episode(task, setup(x)[0], setup(x)[1], k, setup(x)[2]))(KEYS, XS)
    got = rollout.run_episodes(task, setup, KEYS, XS)
    assert got[1]["u_ticks"].shape == (B, task.horizon, 25, 6)
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("chunk", [2, 4])
def test_batched_per_chunk_is_batched_per_environment(chunk):
    task = Toy()
    one = lambda a: rollout.run_until_done(task, setup(a[1])[0], setup(a[1])[1], a[0], setup(a[1])[2]).x  # noqa: E731
    many = lambda a, sims: rollout.run_until_done_batch(task, setup, a[0], a[1], sims=sims).x  # noqa: E731
    want = jax.jit(lambda a: rollout.batched(one, a, chunk))((KEYS, XS))
    got = jax.jit(lambda a: rollout.batched(many, a, chunk, per_chunk=True))((KEYS, XS))
    np.testing.assert_array_equal(want, got)
