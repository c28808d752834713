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
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import wavejax  # noqa: F401  (first: the XLA flags)
import jax

from wavejax import evaluate, policy, tasks

ROOT = Path(__file__).resolve().parents[1]
GIB = 2 ** 30


def analyse(name: str, backend: str, batch: int, size: str, attention: str) -> dict:
    task = tasks.make(name, arch="WA", backend=backend)
    p = task.default_params()
    keys_obs = policy.obs_keys_for(task, "WA")
    pcfg = dataclasses.replace(policy.PolicyConfig(**tasks.model_size(name, size)), attention=attention, arch="WA",
                               obs_keys=keys_obs, action_dim=6)
    obs = task.obs_spec()
    pp = jax.eval_shape(lambda: policy.init(pcfg, jax.random.key(1), sum(obs[k].shape[-1] for k in keys_obs)))
    keys = jax.eval_shape(lambda: evaluate.env_keys(1, batch))
    t0 = time.perf_counter()
    ma = evaluate.make_eval_fn(task, p, pcfg, batch).lower(keys, pp).compile().memory_analysis()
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
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
        args.json.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "commit": commit.stdout.strip(),
                                         "device": jax.devices()[0].device_kind, "date": time.strftime("%Y-%m-%d"),
                                         "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
