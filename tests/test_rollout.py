"""``rollout.pooled`` against ``rollout.run_until_done``, on a toy task whose episodes have known lengths.

The toy task's episode lasts a length drawn from its reset key (1 to 12 policy steps) and sums a number
drawn from each step's key, so the outcome says both when the episode ended and which keys it used. A pool
must give every item exactly what ``run_until_done`` gives it, whatever the width and the refill period.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import rollout

HORIZON, N = 8, 12


class ToyState(NamedTuple):
    done: jax.Array
    t: jax.Array
    length: jax.Array
    total: jax.Array


class ToyTask(NamedTuple):
    horizon: int = HORIZON

    @staticmethod
    def reset(params, key):
        length = jax.random.randint(key, (), 1, 13)
        return ToyState(jnp.bool_(False), jnp.int32(0), length, jnp.float32(0.0))


def toy_actor() -> rollout.Actor:
    def step(astate, ts, key):
        t = ts.t + 1
        new = ToyState(t >= ts.length, t, ts.length, ts.total + jax.random.uniform(key))
        return new, astate + 1, jnp.float32(0.0), None

    return rollout.Actor(init=lambda key, inp: jnp.int32(0), step=step)


def keys(n):
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(3), i))(jnp.arange(n))


@pytest.fixture(scope="module")
def reference():
    task, actor = ToyTask(), toy_actor()
    ts = jax.jit(jax.vmap(lambda k: rollout.run_until_done(task, None, actor, k, None, HORIZON)))(keys(N))
    return jax.tree.map(np.asarray, ts)


@pytest.mark.parametrize("width,segment", [(3, 1), (3, 4), (4, 100), (12, 2)])
def test_pool_gives_each_item_its_own_episode(reference, width, segment):
    task, actor = ToyTask(), toy_actor()
    episode = rollout.Episode(task, lambda k: (None, actor, k, None), HORIZON)
    got = jax.jit(lambda ks: rollout.pooled(episode, ks, width, segment=segment))(keys(N))
    for name, want in reference._asdict().items():
        np.testing.assert_array_equal(np.asarray(getattr(got, name)), want, err_msg=name)
    # the lengths really differ, and some episodes are cut by the horizon: refilling was exercised
    assert len(set(reference.t.tolist())) > 3 and (reference.t == HORIZON).any() and (reference.t < HORIZON).any()
    np.testing.assert_array_equal(reference.t, np.minimum(reference.length, HORIZON))


def test_pool_rejects_a_batch_that_is_not_a_multiple_of_its_width():
    episode = rollout.Episode(ToyTask(), lambda k: (None, toy_actor(), k, None), HORIZON)
    with pytest.raises(ValueError, match="batch = 12 is not a multiple of width = 5"):
        rollout.pooled(episode, keys(N), 5)
    with pytest.raises(ValueError, match="segment = 0; must be >= 1"):
        rollout.pooled(episode, keys(N), 4, segment=0)
