"""A hyperparameter scan on Lift: several WA models trained at once (vmapped over seed, learning rate,
weight decay, dropout), each then evaluated by one sweep over the stacked params.

    python experiments/lift_scan.py --dataset runs/sweep_demo/data --out runs/lift_scan \\
        [--seeds 0 1] [--lrs 1e-3 3e-4] [--weight-decay 0.01] [--dropout 0.1] [--epochs 10] [--eval-envs 10]
        [--size cpu ...]

Sizes change shapes, so ``--size`` takes several presets and loops over them. Writes ``<out>/scan.json``
(command, configs, per-member validation loss and rollout success, timings, device, date).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path

from wavejax.cli import set_xla_flags  # noqa: E402

set_xla_flags()

import jax  # noqa: E402

from wavejax import sweep, train  # noqa: E402
from wavejax.cli import MODEL_SIZES  # noqa: E402
from wavejax.policy import PolicyConfig  # noqa: E402
from wavejax.train import TrainConfig  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--arch", default="WA")
    p.add_argument("--size", nargs="+", default=["cpu"], help=f"presets: {sorted(MODEL_SIZES)}")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--lrs", nargs="+", type=float, default=[1e-3, 3e-4])
    p.add_argument("--weight-decay", nargs="+", type=float, default=[0.01])
    p.add_argument("--dropout", nargs="+", type=float, default=[0.1])
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--eval-envs", type=int, default=10)
    args = p.parse_args(argv)
    members = [{"seed": s, "lr_max": lr, "lr_min": lr / 10, "weight_decay": wd, "dropout": dr}
               for s, lr, wd, dr in itertools.product(args.seeds, args.lrs, args.weight_decay, args.dropout)]
    out = Path(args.out)
    report = {"command": " ".join(["python"] + sys.argv), "device": str(jax.devices()[0]),
              "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "sizes": []}
    for size in args.size:
        tcfg = TrainConfig(task="lift", arch=args.arch, dataset=args.dataset, out=str(out / size),
                           epochs=args.epochs, eval_every=args.epochs, eval_envs=0, period_epochs=args.epochs,
                           batch=args.batch, passes=1.0, seed=0)
        pcfg = PolicyConfig(**MODEL_SIZES[size])
        t0 = time.perf_counter()
        evaluation = sweep.SweepConfig(seeds=1, envs=args.eval_envs, chunk=args.eval_envs * len(members))
        s = train.scan(tcfg, pcfg, members, eval_cfg=evaluation)
        total = time.perf_counter() - t0
        print(f"size {size}: {len(members)} members, training {s['seconds']} s, total {total:.0f} s")
        print(f"{'seed':>4} {'lr_max':>8} {'wd':>6} {'dropout':>7} {'val loss':>9} {'rollout success':>15}")
        for m in s["members"]:
            h = m["hyper"]
            print(f"{h['seed']:>4} {h['lr_max']:>8.1e} {h['weight_decay']:>6.3f} {h['dropout']:>7.2f} "
                  f"{m['val_loss']:>9.4f} {m['rollout_success']:>15.2f}")
        report["sizes"].append({"size": size, "policy": dataclasses.asdict(s["policy_config"]),
                                "train": dataclasses.asdict(tcfg), "members": s["members"],
                                "history": s["history"], "train_seconds": s["seconds"],
                                "total_seconds": round(total, 1), "eval_envs": args.eval_envs})
    out.mkdir(parents=True, exist_ok=True)
    (out / "scan.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'scan.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
