"""Memory of one evaluation program, from XLA's compiled memory analysis (compiled, never run).

    python benchmarks/eval_memory.py [--tasks wipe] [--backend c] [--batch 500] [--attention stream]
                                     [--size paper] [--json out.json]

For each task: the evaluation program of ``evaluate.make_eval_fn`` (one chunk of ``--batch`` environments,
an untrained policy of the task's ``--size``) is lowered and compiled for this machine's first device,
and XLA's analysis gives its temporary, argument and output bytes. It works on a CPU as on a GPU, so a
program that would not fit a card can be sized on the CPU first.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # run.py

import wavejax  # noqa: F401,E402  (first: the XLA flags)
import jax  # noqa: E402

from run import code_version, untrained_policy  # noqa: E402
from wavejax import evaluate, policy, tasks  # noqa: E402

GIB = 2 ** 30


def analyse(name: str, backend: str, batch: int, size: str, attention: str) -> dict:
    task = tasks.make(name, arch="WA", backend=backend)
    pcfg, pp = untrained_policy(task, size, attention)
    keys = jax.eval_shape(lambda: evaluate.env_keys(1, batch))
    t0 = time.perf_counter()
    ma = evaluate.make_eval_fn(task, task.default_params(), pcfg, batch).lower(keys, pp).compile().memory_analysis()
    return {"task": name, "backend": backend, "batch": batch, "size": size, "attention": attention,
            "params": sum(x.size for x in jax.tree.leaves(pp)), "temp_gib": ma.temp_size_in_bytes / GIB,
            "argument_gib": ma.argument_size_in_bytes / GIB, "output_gib": ma.output_size_in_bytes / GIB,
            "compile_s": round(time.perf_counter() - t0, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["wipe"], choices=sorted(tasks.REGISTRY))
    ap.add_argument("--backend", default="c", choices=["mjx", "c"])
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--size", default="paper", choices=tasks.SIZES)
    ap.add_argument("--attention", default="stream", choices=policy.ATTENTIONS)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    rows = [analyse(name, args.backend, args.batch, args.size, args.attention) for name in args.tasks]
    for r in rows:
        print(f"{r['task']:5} {r['backend']:3} batch {r['batch']} {r['size']} {r['attention']}: params "
              f"{r['params'] / 1e6:.1f}M; temp {r['temp_gib']:.2f} GiB, arguments {r['argument_gib']:.2f} GiB "
              f"(compiled in {r['compile_s']} s)")
    if args.json:
        args.json.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "code": code_version(),
                                         "device": jax.devices()[0].device_kind, "date": time.strftime("%Y-%m-%d"),
                                         "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
