"""What a refill check of session 10's pool should cost: a vmapped Lift reset of 50 slots, the same with a
per-slot select of every leaf against a second state, and one policy step of the same 50 for scale.

    WAVEJAX_CPU_DEVICES=1 python benchmarks/pool_s10/reset_cost.py > reset_cost.txt

Prints, for each, the first call (compile + run) and the min and median of 5 repeats. Runs on main's tree.
"""

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))  # benchmarks/run.py

from wavejax.cli import _setup_jax

_setup_jax(cache=False)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import run as run_bench  # noqa: E402

from wavejax import tasks  # noqa: E402

SLOTS = 50


def timed(fn, *args, reps=5):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return first, min(times), sorted(times)[len(times) // 2]


def main():
    task = tasks.make("lift", arch="MA")
    p = task.default_params()
    keys = jax.random.split(jax.random.key(0), SLOTS)
    reset = jax.vmap(lambda k: task.reset(p, k))

    def refill(k, mask):
        fresh, old = reset(k), reset(jnp.flip(k, 0))
        return jax.tree.map(lambda a, b: jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), fresh, old)

    step = jax.vmap(run_bench.episode_fn(task, "policy", 1))
    mask = jnp.arange(SLOTS) % 3 == 0
    for name, fn, args in [(f"vmapped reset x{SLOTS}", jax.jit(reset), (keys,)),
                           (f"two resets + per-slot select x{SLOTS}", jax.jit(refill), (keys, mask)),
                           (f"one policy step (25 ticks) x{SLOTS}, from reset", jax.jit(step), (keys,))]:
        print("%s: first %.2f s, min %.4f s, median %.4f s" % (name, *timed(fn, *args)), flush=True)


if __name__ == "__main__":
    main()
