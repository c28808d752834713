"""A hyperparameter scan on Lift: several WA models trained at once (vmapped over seed, learning rate,
weight decay, dropout), each then evaluated by one sweep over the stacked params.

    python experiments/lift_scan.py --dataset runs/sweep_demo/data --out runs/lift_scan \\
        [--seeds 0 1] [--lrs 1e-3 3e-4] [--weight-decay 0.01] [--dropout 0.1] [--epochs 10] [--eval-envs 10]
        [--size cpu paper] [--backend auto|mjx|c] [--chunk N]

A thin caller of ``wavejax scan``: sizes change shapes, so each ``--size`` is one scan, into
``<out>/<size>/`` (``scan.json`` with the command, configs, per-member losses and rollout success, timings,
device and date; ``scan.csv``; ``member_<i>/last.ckpt``). The members are seeds x lrs x weight decays x
dropouts, with ``lr_min = lr_max / 10``; for one size this is

    wavejax scan --dataset D --out OUT/cpu --size cpu --hyper seed=0,1 --hyper lr_max=1e-3,3e-4 \\
        --hyper weight_decay=0.01 --hyper dropout=0.1 --lr-min-ratio 0.1 --set epochs=10 \\
        --set period_epochs=10 --set batch=128 --set passes=1.0 --set seed=0 --envs 10 --backend auto

(and ``--chunk N`` where given: the evaluation's rollouts run at once; the backend's default otherwise).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from wavejax import cli, physics, tasks


def scan_argv(args, size: str) -> list[str]:
    """The ``wavejax scan`` arguments of one size."""
    values = lambda xs: ",".join(str(x) for x in xs)
    return ["scan", "--task", "lift", "--arch", args.arch, "--dataset", args.dataset,
            "--out", str(Path(args.out) / size), "--size", size,
            "--hyper", f"seed={values(args.seeds)}", "--hyper", f"lr_max={values(args.lrs)}",
            "--hyper", f"weight_decay={values(args.weight_decay)}", "--hyper", f"dropout={values(args.dropout)}",
            "--lr-min-ratio", "0.1", "--set", f"epochs={args.epochs}", "--set", f"period_epochs={args.epochs}",
            "--set", f"batch={args.batch}", "--set", "passes=1.0", "--set", "seed=0",
            "--envs", str(args.eval_envs), "--backend", args.backend] + \
        (["--chunk", str(args.chunk)] if args.chunk else [])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--arch", default="WA")
    p.add_argument("--size", nargs="+", default=["cpu"], choices=tasks.SIZES,
                   help="model size presets: cpu, paper (Lift's size in the paper)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--lrs", nargs="+", type=float, default=[1e-3, 3e-4])
    p.add_argument("--weight-decay", nargs="+", type=float, default=[0.01])
    p.add_argument("--dropout", nargs="+", type=float, default=[0.1])
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--eval-envs", type=int, default=10)
    p.add_argument("--backend", default="auto", choices=physics.CHOICES,
                   help="where the rollouts' physics runs (wavejax.physics): auto (mujoco C on a CPU, MJX on a GPU)")
    p.add_argument("--chunk", type=int, default=None,
                   help="evaluation rollouts run at once (default: the backend's, rollout.default_chunk)")
    args = p.parse_args(argv)
    for size in args.size:
        print(f"--- size {size}: wavejax {' '.join(scan_argv(args, size))}", flush=True)
        rc = cli.main(scan_argv(args, size))
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
