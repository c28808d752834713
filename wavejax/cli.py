"""The ``wavejax`` command. This is an entry point: it sets XLA's flags before jax is imported."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

# MJX under vmap on CPU degrades by orders of magnitude with XLA's fusion emitters (see README).
CPU_XLA_FLAGS = "--xla_cpu_use_fusion_emitters=false"


def _setup_jax(cache: bool) -> None:
    if "jax" not in sys.modules:
        flags = os.environ.get("XLA_FLAGS", "")
        if "xla_cpu_use_fusion_emitters" not in flags:
            os.environ["XLA_FLAGS"] = (flags + " " + CPU_XLA_FLAGS).strip()
    import jax

    if cache:
        path = Path(os.environ.get("WAVEJAX_CACHE", Path.home() / ".cache" / "wavejax" / "jax"))
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _progress(kept, attempted, seconds, target):
    bar = int(30 * kept / max(target, 1))
    print(f"\r[{'#' * bar}{'.' * (30 - bar)}] kept {kept}/{target}  attempted {attempted}  {seconds:6.1f} s",
          end="", flush=True)


def cmd_collect(args) -> int:
    _setup_jax(not args.no_cache)
    import jax

    from wavejax import data, operators, tasks

    task = tasks.make(args.task, arch="WA", horizon=args.horizon)
    operator = operators.make(args.task)
    print(f"collecting {args.demos} {args.task} demonstrations by wave teleoperation "
          f"(batch {args.batch}, horizon {task.horizon} steps, {jax.devices()[0].platform})")
    arrays, stats = data.collect(task, operator, args.demos, seed=args.seed, batch=args.batch,
                                 chunk=args.chunk,
                                 progress=lambda k, a, s: _progress(k, a, s, args.demos))
    print()
    if stats.kept == 0:
        print("no successful demonstration; nothing written", file=sys.stderr)
        return 1
    manifest = {
        "task": args.task, "seed": args.seed, "horizon": task.horizon, "batch": args.batch,
        "controller": "wave_impedance", "loop": task.loop,
        "gains": {k: [float(x) for x in jax.numpy.ravel(v)] for k, v in task.default_params().gains._asdict().items()},
        "kept": stats.kept, "succeeded": stats.succeeded, "attempted": stats.attempted, "nan": stats.nan,
        "seconds": round(stats.seconds, 2), "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "device": str(jax.devices()[0]),
    }
    out = data.save(args.out, arrays, manifest)
    summary = {"demos_kept": stats.kept, "operator_success_rate": round(stats.success_rate, 4),
               "attempted": stats.attempted, "nan_episodes": stats.nan, "seconds": round(stats.seconds, 1),
               "mean_length_steps": float(arrays["length"].mean()), "out": str(out)}
    print(json.dumps(summary, indent=2))
    return 0 if stats.kept >= args.demos else 2


def _positive(name):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is not an integer") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name} = {value}; must be >= 1")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wavejax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("collect", help="collect wave-teleoperated demonstrations with a scripted operator")
    p.add_argument("task", help="task name (lift)")
    p.add_argument("--demos", type=_positive("--demos"), default=200, help="successful demos to keep")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=_positive("--batch"), default=64, help="episodes simulated at once")
    p.add_argument("--chunk", type=_positive("--chunk"), default=32, help="vmap chunk inside a batch")
    p.add_argument("--horizon", type=_positive("--horizon"), default=None, help="policy steps per episode")
    p.add_argument("--no-cache", action="store_true", help="disable JAX's persistent compilation cache")
    p.set_defaults(func=cmd_collect)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "batch", 1) % getattr(args, "chunk", 1) and args.chunk < args.batch:
        build_parser().error(f"--batch = {args.batch} must be a multiple of --chunk = {args.chunk}")
    try:
        return args.func(args)
    except ValueError as e:
        print(f"wavejax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
