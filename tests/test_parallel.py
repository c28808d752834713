"""Local devices (wavejax.parallel): how many a batch is split over, the 1-D meshes, and trees placed on
them and back. Runs on however many CPU devices the session has (one per core, ``WAVEJAX_CPU_DEVICES``);
the two-device part where there are two."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import parallel


def test_most_dividing_takes_the_most_devices_that_split_the_batch_evenly():
    assert [parallel.most_dividing(n, 4) for n in (1, 2, 3, 4, 6, 7, 8, 12)] == [1, 2, 3, 4, 3, 1, 4, 4]
    assert parallel.most_dividing(12, 8) == 6 and parallel.most_dividing(3, 8) == 3  # up to the batch
    local = jax.local_device_count()
    assert parallel.most_dividing(3 * local) == local and parallel.most_dividing(1) == 1


def test_one_device_is_unsharded_and_too_many_are_refused():
    """One device: no mesh, and placing, fetching and jitting are plain jax; more devices than there are is
    a ValueError that says how to make more on a CPU."""
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "b": jnp.ones(3)}
    assert parallel.mesh(1, "batch") is None
    assert parallel.replicate(tree, None) is tree and parallel.unreplicate(tree, None) is tree
    fn = lambda t: t["w"] @ t["b"]  # noqa: E731
    np.testing.assert_array_equal(parallel.jit_on(fn, None)(tree), [3.0, 12.0])
    local = jax.local_device_count()
    with pytest.raises(ValueError, match=f"devices = {local + 1}, but there are {local} local devices.*"
                                         "WAVEJAX_CPU_DEVICES"):
        parallel.mesh(local + 1, "batch")


def test_a_tree_is_replicated_on_a_two_device_mesh_and_fetched_back_uncommitted():
    if jax.local_device_count() < 2:
        pytest.skip("one local device")
    m = parallel.mesh(2, "data")
    assert m.axis_names == ("data",) and m.devices.tolist() == jax.local_devices()[:2]
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "b": jnp.ones(3)}
    placed = parallel.replicate(tree, m)
    for x in jax.tree.leaves(placed):
        assert x.sharding.is_fully_replicated and len(x.sharding.device_set) == 2
    out = parallel.jit_on(lambda t: t["w"] @ t["b"], m)(placed)
    assert out.sharding.is_fully_replicated and len(out.sharding.device_set) == 2
    np.testing.assert_array_equal(out, [3.0, 12.0])
    back = parallel.unreplicate(placed, m)
    for x, y in zip(jax.tree.leaves(back), jax.tree.leaves(tree)):
        assert len(x.sharding.device_set) == 1
        np.testing.assert_array_equal(x, y)
    # fetched back, it goes with an array on another device, as a rollout spread over other devices needs;
    # the replicated one is refused there
    other = jax.device_put(jnp.ones(3), jax.local_devices()[1])
    add = jax.jit(lambda t, y: t["b"] + y)
    assert add(back, other).sharding.device_set == {jax.local_devices()[1]}
    with pytest.raises(ValueError, match="incompatible devices"):
        add(placed, other)
