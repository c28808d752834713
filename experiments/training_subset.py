"""Write the part of a dataset that training some architectures reads, to carry it where size matters.

    python experiments/training_subset.py runs/door500 runs/door500_lite --task door --archs MA WA WA_INT

The copy has no per-tick waves (``u_ticks``), so it cannot be replayed; its manifest names its source.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from wavejax import collect  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src")
    ap.add_argument("out")
    ap.add_argument("--task", required=True)
    ap.add_argument("--archs", nargs="+", required=True)
    args = ap.parse_args(argv)
    m = collect.training_subset(args.src, args.out, args.task, args.archs)
    size = os.path.getsize(os.path.join(args.out, "demos.npz")) / 2**20
    print(f"{args.out}: {sorted(m['arrays'])}, {size:.1f} MiB")


if __name__ == "__main__":
    main()
