"""The task-space inertia's factorisation on the CPU: LAPACK (``jnp.linalg.cholesky`` and
``jax.scipy.linalg.solve_triangular``) against the unrolled loops of ``wavejax.controllers``.

    python benchmarks/linalg_cost.py [--batch 500] [--reps 3]

Times the Cholesky factor of a batch of SPD 7 x 7 matrices and the two triangular solves of
``controllers.task_inertia`` (``L b = J^T`` and ``L^T x = b`` for a 6 x 7 ``J``), vmapped and jitted, both ways
in one process, and prints the largest difference between them and each rep's times
(docs/performance.md#task-space-inertia).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--calls", type=int, default=100, help="calls timed per rep")
    args = ap.parse_args(argv)

    from wavejax import controllers  # first: importing wavejax sets XLA's flags (wavejax.env), before jax
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.scipy.linalg import solve_triangular

    rng = np.random.default_rng(0)
    a = rng.normal(size=(args.batch, 7, 7)).astype(np.float32)
    mass = a @ a.transpose(0, 2, 1) + 7 * np.eye(7, dtype=np.float32)
    jac = rng.normal(size=(args.batch, 6, 7)).astype(np.float32)

    def lapack(m, j):
        low = jnp.linalg.cholesky(m)
        b = solve_triangular(low, j.T, lower=True)
        return low, b, solve_triangular(low.T, b, lower=False)

    def unrolled(m, j):
        low = controllers.cholesky(m)
        b = controllers.triangular_solve(low, j.T, lower=True)
        return low, b, controllers.triangular_solve(low.T, b, lower=False)

    fns = {"lapack": jax.jit(jax.vmap(lapack)), "unrolled": jax.jit(jax.vmap(unrolled))}
    outs = {k: f(mass, jac) for k, f in fns.items()}
    diff = max(float(jnp.max(jnp.abs(x - y))) for x, y in zip(outs["lapack"], outs["unrolled"]))
    print(f"# {jax.devices()[0].platform}, batch {args.batch}; largest difference {diff:.1e}")
    print(f"{'rep':>3} {'lapack ms':>10} {'unrolled ms':>12} {'ratio':>6}")
    for rep in range(args.reps):
        ms = {}
        for k, f in fns.items():
            jax.block_until_ready(f(mass, jac))
            t0 = time.perf_counter()
            for _ in range(args.calls):
                jax.block_until_ready(f(mass, jac))
            ms[k] = (time.perf_counter() - t0) / args.calls * 1e3
        print(f"{rep:>3} {ms['lapack']:>10.3f} {ms['unrolled']:>12.3f} {ms['lapack'] / ms['unrolled']:>6.2f}")


if __name__ == "__main__":
    main()
