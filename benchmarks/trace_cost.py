"""What a rollout program costs before it runs: tracing, lowering and XLA compilation, for the batch-first
loops (``rollout.run_until_done_batch``, ``rollout.run_episodes``: what evaluation, sweeps and collection
use) against ``vmap`` of the one-environment loops (``run_until_done``, ``run_episode``), in one process.

Both run on the MJX backend and go through ``rollout.batched`` with the same chunks (the batch-first
loops as its ``per_chunk`` functions, given each chunk's simulation ids), and the script reports whether their outputs
are bitwise equal and, where not, by how much they differ (the two are compiled apart, so float rounding
may differ, and a closed loop grows it). Under vmap a ``while_loop`` or ``scan`` finds which parts of its
carry are batched by batching its whole body (here 25 MJX ticks with the solver's loops) until that stops
changing, then once more; batch-first, the body is batched once, while it is traced
(docs/performance.md#tracing).

    python benchmarks/trace_cost.py --task lift --horizon 40 --batch 4 --chunk 2 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.join(HERE, ".."), HERE]


def programs(task_name: str, horizon: int, chunk: int):
    """{name: (batch-first fn, vmapped fn, args builder)} for the evaluation and the collection loops."""
    # first: importing wavejax sets XLA's flags (wavejax.env), before jax
    from wavejax import collect, policy, rollout, tasks
    from wavejax.policy import PolicyConfig
    import jax
    import jax.numpy as jnp

    task = tasks.make(task_name, arch="WA", horizon=horizon, backend="mjx")
    p = task.default_params()
    keys = policy.obs_keys_for(task, "WA")
    pcfg = PolicyConfig(layers=1, heads=2, embed=32, hidden=64, context=6, dropout=0.0, obs_keys=keys,
                        action_dim=7 if task.has_gripper else 6)
    obs = jax.eval_shape(task.reset, p, jax.random.key(0)).obs
    dim = sum(obs[k].shape[-1] for k in keys)
    pp = policy.init(pcfg, jax.random.key(1), dim, policy.identity_norm(dim, pcfg.action_dim)
                     | {"act_std": jnp.full(pcfg.action_dim, 3.0)})  # so the random policy moves the arm
    actor = rollout.policy_actor(task, p, pcfg)
    # (outcomes, floats): success, NaN and steps taken; the final qpos (and the collection's records)
    outcome = lambda ts, *more: ((ts.success, ts.nan, ts.t), (ts.data.qpos, *more))  # noqa: E731
    eval_first = lambda k, sims: outcome(rollout.run_until_done_batch(task, lambda _: (p, actor, pp), k,  # noqa: E731
                                                                      sims=sims))
    eval_vmap = lambda k: outcome(rollout.run_until_done(task, p, actor, k, pp))  # noqa: E731
    out = {"evaluate": (lambda k: rollout.batched(eval_first, k, chunk, per_chunk=True, backend=task.backend),
                        lambda k: rollout.batched(eval_vmap, k, chunk, backend=task.backend),
                        lambda n: (jax.random.split(jax.random.key(0), n),))}
    tele = rollout.teleop_actor(task, p, tasks.operator(task.name))
    col_first = lambda a, sims: outcome(*rollout.run_episodes(task, lambda s: (p, tele, s), *a, sims=sims))  # noqa: E731
    col_vmap = lambda a: outcome(*rollout.run_episode(task, p, tele, *a))  # noqa: E731
    out["collect"] = (lambda a: rollout.batched(col_first, a, chunk, per_chunk=True, backend=task.backend),
                      lambda a: rollout.batched(col_vmap, a, chunk, backend=task.backend),
                      lambda n: ((jax.random.split(jax.random.key(0), n), collect.live_scripts(n, horizon)),))
    return out


def measure(fn, args) -> dict:
    import jax

    jitted = jax.jit(fn)
    t0 = time.perf_counter()
    traced = jitted.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    t4 = time.perf_counter()
    return {"trace_s": t1 - t0, "lower_s": t2 - t1, "compile_s": t3 - t2, "run_s": t4 - t3}, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="lift", choices=["lift", "door", "wipe"])
    ap.add_argument("--horizon", type=int, default=40, help="policy steps per episode")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--chunk", type=int, default=2)
    ap.add_argument("--loops", nargs="+", default=["evaluate", "collect"], choices=["evaluate", "collect"])
    ap.add_argument("--json", help="write the rows here too")
    args = ap.parse_args(argv)

    progs = programs(args.task, args.horizon, args.chunk)  # imports wavejax, then jax
    import jax
    import numpy as np

    from run import cpu_name

    rows = []
    for name, (first, vmapped, make_args) in progs.items():
        if name not in args.loops:
            continue
        fn_args = make_args(args.batch)
        (a, out_a), (b, out_b) = measure(first, fn_args), measure(vmapped, fn_args)
        pairs = lambda i: list(zip(jax.tree.leaves(out_a[i]), jax.tree.leaves(out_b[i])))  # noqa: E731
        outcomes = all(np.array_equal(x, y) for x, y in pairs(0))
        same = outcomes and all(np.array_equal(x, y) for x, y in pairs(1))
        diff = max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)))) for x, y in pairs(1))
        for form, m in (("batch-first", a), ("vmap", b)):
            rows.append({"task": args.task, "loop": name, "form": form, **{k: round(v, 2) for k, v in m.items()},
                         "same_outcomes": outcomes, "bitwise_same": same, "max_abs_diff": diff})
    print(f"# {cpu_name()}, {os.cpu_count()} CPUs, jax {jax.__version__}, "
          f"{jax.local_device_count()} {jax.default_backend()} devices; horizon {args.horizon}, batch "
          f"{args.batch}, chunk {args.chunk}")
    cols = ["task", "loop", "form", "trace_s", "lower_s", "compile_s", "run_s", "same_outcomes", "bitwise_same",
            "max_abs_diff"]
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(str(r[c]) for c in cols))
    for i in range(0, len(rows), 2):
        print(f"# {rows[i]['loop']}: vmap / batch-first trace {rows[i + 1]['trace_s'] / rows[i]['trace_s']:.2f}x, "
              f"trace+lower+compile {sum(rows[i + 1][k] for k in ('trace_s', 'lower_s', 'compile_s')) / sum(rows[i][k] for k in ('trace_s', 'lower_s', 'compile_s')):.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": cpu_name(), "cpus": os.cpu_count(),
                       "jax": jax.__version__, "args": vars(args), "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
