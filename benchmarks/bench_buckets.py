"""Stream-attention training with the demonstrations grouped by length (``TrainConfig.data.length_buckets``)
against one group, on a real dataset, timed in turn in one process.

    python benchmarks/bench_buckets.py --dataset runs/wipe500c --task wipe --arch WA [--size cpu]
                                       [--buckets 1 4] [--batch 8] [--passes 2] [--rounds 3] [--json out.json]

For each bucket count it prints the epoch plan (the groups' sizes and the lengths they are padded to), the
positions an epoch computes, and the predicted speed-up: the first count's positions a step over this one's.
Then each count's jitted epoch (``train.make_epoch_fn``, what ``wavejax train`` runs) is called once to
compile and ``--rounds`` times more, the counts taking turns (A B A B ...), so that a machine whose speed
drifts, as this shared one does, slows both alike. Reported: seconds a step (median over rounds), the ratio
to the first count, and the compiling call's seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="a folder written by `wavejax collect`")
    p.add_argument("--task", required=True)
    p.add_argument("--arch", default="WA")
    p.add_argument("--size", default="cpu", choices=("cpu", "paper"),
                   help="a network size of `wavejax train --size`: cpu, or paper (the task's)")
    p.add_argument("--buckets", type=int, nargs="+", default=[1, 4],
                   help="length_buckets to compare; the first is the baseline")
    p.add_argument("--batch", type=int, default=8, help="demonstrations a step")
    p.add_argument("--passes", type=float, default=2.0, help="passes over the demonstrations an epoch (the timed unit)")
    p.add_argument("--rounds", type=int, default=3, help="timed epochs of each count, after its compiling one")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    # first: importing wavejax sets XLA's flags (wavejax.env), before jax
    from wavejax import api, config, optim, parallel, policy, train
    import jax
    import numpy as np

    from run import code_version, cpu_name

    base, pcfg = api.train_configs(args.task, args.dataset, "", args.arch, args.size, policy={"attention": "stream"},
                                   batch=args.batch, passes=args.passes, eval_envs=0)
    base, _, pcfg, seq, _, norm, _ = train.prepare(base, pcfg, backend="mjx")  # no rollouts: any backend
    params = policy.init(pcfg, jax.random.key(0), int(seq.obs.shape[-1]), norm)
    runs = []
    for k in args.buckets:
        tcfg = config.replace(base, length_buckets=k)
        plan = train.epoch_plan(tcfg, pcfg, seq)
        mesh = train.data_mesh(tcfg)
        fn = train.make_epoch_fn(pcfg, tcfg, seq, plan)
        lengths = [int(seq.obs.shape[1]) if n is None else n for n in plan.lengths]
        positions = sum(s * args.batch * n for s, n in zip(plan.steps_per_group, lengths))
        runs.append({"buckets": k, "fn": fn, "state": parallel.replicate((params, optim.init(params)), mesh),
                     "groups": [len(g) for g in plan.groups], "lengths": lengths, "steps": plan.steps,
                     "positions_per_step": positions / plan.steps, "times": []})

    def call(r, key):
        p_, o_ = r["state"]
        t0 = time.perf_counter()
        p_, o_, m = jax.block_until_ready(r["fn"](p_, o_, key))
        r["state"] = (p_, o_)
        return time.perf_counter() - t0, float(m["loss"])

    for r in runs:
        r["compile_s"], _ = call(r, jax.random.key(1))
    for i in range(args.rounds):
        for r in runs:
            s, loss = call(r, jax.random.key(2 + i))
            r["times"].append(s / r["steps"])
            r["loss"] = loss

    real = np.asarray(seq.length)
    print(f"# {args.task} {args.arch}, {len(real)} training demonstrations (lengths: mean {real.mean():.0f}, "
          f"longest {real.max()}), size {args.size}, batch {args.batch}, {args.passes} passes an epoch; "
          f"{cpu_name() if jax.default_backend() == 'cpu' else jax.devices()[0].device_kind}, "
          f"{jax.local_device_count()} devices; {time.strftime('%Y-%m-%d %H:%M')}")
    print(f"{'buckets':>7} {'groups (size: padded length)':<44} {'steps':>5} {'positions/step':>14} "
          f"{'predicted':>9} {'s/step':>8} {'speed-up':>8} {'compile s':>9}")
    first = runs[0]
    rows = []
    for r in runs:
        med = float(np.median(r["times"]))
        row = {"buckets": r["buckets"], "groups": r["groups"], "lengths": r["lengths"], "steps": r["steps"],
               "positions_per_step": r["positions_per_step"],
               "predicted_speedup": first["positions_per_step"] / r["positions_per_step"],
               "seconds_per_step": med, "seconds_per_step_rounds": r["times"],
               "speedup": float(np.median(first["times"])) / med, "compile_s": r["compile_s"], "last_loss": r["loss"]}
        rows.append(row)
        groups = ", ".join(f"{g}: {n}" for g, n in zip(r["groups"], r["lengths"]))
        print(f"{r['buckets']:>7} {groups:<44} {r['steps']:>5} {r['positions_per_step']:>14.0f} "
              f"{row['predicted_speedup']:>8.2f}x {med:>8.4f} {row['speedup']:>7.2f}x {r['compile_s']:>9.1f}")
    if args.json:
        meta = {"args": vars(args), "cpu": cpu_name(), "backend": jax.default_backend(),
                "devices": jax.local_device_count(), "jax": jax.__version__, "code": code_version(),
                "date": time.strftime("%Y-%m-%dT%H:%M:%S")}
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
