"""Reproduce Table I (Lift) of the paper: collect demos, train MA / WA / WA_OSC / WA_INT, evaluate 50 x 10.

    python experiments/lift_table.py --out runs/lift_table [--demos 200] [--size lift] [--epochs 500]
        [--archs MA WA WA_OSC WA_INT] [--dataset DIR] [--osc-dataset DIR] [--max-train-seconds S] [--set FIELD=VALUE ...]
    python experiments/lift_table.py --combine runs/a runs/b ... --out runs/lift_table

Architectures may run in separate processes (one ``--archs`` each, sharing one ``--dataset``), which on a GPU
machine lets their compilations use the host's cores in parallel; ``--combine`` then joins their results.

Writes ``<out>/results.json`` and ``<out>/results.md`` (the table beside the paper's numbers, with the
command, configs, device and date). The defaults are the paper's sizes (SPEC §5-§7); on a CPU use
``--size cpu`` and fewer epochs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from wavejax.cli import set_xla_flags  # noqa: E402

set_xla_flags()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from wavejax import architectures, data, evaluate, operators, tasks, train  # noqa: E402
from wavejax.cli import MODEL_SIZES, _override  # noqa: E402
from wavejax.policy import PolicyConfig  # noqa: E402
from wavejax.train import TrainConfig  # noqa: E402

PAPER = {"MA": (0.964, 0.031), "WA": (0.83, 0.039), "WA_OSC": (0.87, 0.044), "WA_INT": (0.89, 0.047)}


def write_results(out: Path, rows, runs, manifests, t0):
    meta = {"command": " ".join(["python"] + sys.argv), "device": str(jax.devices()[0]),
            "date": time.strftime("%Y-%m-%d"), "total_seconds": round(time.perf_counter() - t0, 1),
            "datasets": {t: {k: m.get(k) for k in ("kept", "attempted", "seconds", "loop", "controller", "sha256")}
                         for t, m in manifests.items()}}
    _write(out, meta, rows, runs)


def _write(out: Path, meta, rows, runs):
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"meta": meta, "rows": rows, "runs": runs}, indent=2))
    lines = [f"# Lift (Table I) — {meta['date']} on {meta['device']}", "", f"Command: `{meta['command']}`", "",
             "| arch | ours mean ± sd | paper mean ± sd | NaN | epochs | stop | median s/epoch | eval s (500) "
             "| eval compile s | repeat agrees |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        pm, ps = PAPER.get(r["arch"], (float("nan"), float("nan")))
        stop = "threshold" if r.get("stopped_early") else "time" if r.get("stopped_on_time") else "epochs"
        lines.append(f"| {r['arch']} | {r['mean']:.3f} ± {r['sd']:.3f} | {pm:.3f} ± {ps:.3f} | {r['nan_episodes']} | "
                     f"{r['epochs']} | {stop} | {r['median_epoch_seconds']:.2f} | {r['seconds']:.1f} | "
                     f"{r.get('eval_compile_seconds', float('nan')):.1f} | {r.get('repeat_agreement', float('nan')):.3f} |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def combine(parts, out: Path):
    """Join the results of runs made in separate processes into one table."""
    rows, runs, metas = [], {}, []
    for part in parts:
        r = json.loads((Path(part) / "results.json").read_text())
        rows += r["rows"]
        runs.update(r["runs"])
        metas.append(r["meta"])
    meta = dict(metas[0], command=" ; ".join(m["command"] for m in metas),
                total_seconds=max(m["total_seconds"] for m in metas))
    _write(out, meta, rows, runs)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/lift_table")
    ap.add_argument("--demos", type=int, default=200)
    ap.add_argument("--demo-batch", type=int, default=128)
    ap.add_argument("--size", default="lift", choices=sorted(MODEL_SIZES))
    ap.add_argument("--epochs", type=int, default=500)
    ap.add_argument("--archs", nargs="+", default=list(PAPER))
    ap.add_argument("--chunk", type=int, default=500, help="evaluation chunk (500: all rollouts at once)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--envs", type=int, default=50)
    ap.add_argument("--dataset", help="dataset folder to use or create (default: <out>/data)")
    ap.add_argument("--osc-dataset", help="WA_OSC's dataset, teleoperated through its own slave controller "
                    "(default: <out>/data_WA_OSC)")
    ap.add_argument("--max-train-seconds", type=float, default=0.0, help="wall-clock budget per training (0: none)")
    ap.add_argument("--combine", nargs="+", metavar="DIR", help="join results.json of these runs into --out")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a TrainConfig field")
    args = ap.parse_args()

    out = Path(args.out)
    if args.combine:
        combine(args.combine, out)
        return
    t0 = time.perf_counter()
    datasets = {}

    def dataset_for(arch):
        """The impedance-slave dataset (MA, WA, WA_INT) or WA_OSC's own, collected here if missing."""
        teleop = "WA" if architectures.demo_controller(arch) in (None, "wave_impedance") else arch
        if teleop not in datasets:
            given = args.dataset if teleop == "WA" else args.osc_dataset
            ds = Path(given) if given else out / ("data" if teleop == "WA" else f"data_{teleop}")
            if not (ds / "manifest.json").is_file():
                task = tasks.make("lift", arch=teleop)
                arrays, stats = data.collect(task, operators.make("lift"), args.demos, batch=args.demo_batch,
                                             chunk=args.demo_batch)
                data.save(ds, arrays, {"task": "lift", "horizon": task.horizon, "kept": stats.kept,
                                       "succeeded": stats.succeeded, "attempted": stats.attempted,
                                       "controller": task.arch.controller, "arch": teleop,
                                       "seconds": round(stats.seconds, 2), "loop": task.loop})
                print(f"collected {stats.kept}/{stats.attempted} ({teleop}) in {stats.seconds:.1f} s", flush=True)
            datasets[teleop] = ds
        return datasets[teleop]

    rows, runs = [], {}
    for arch in args.archs:
        ds = dataset_for(arch)
        tcfg = _override(TrainConfig, TrainConfig(task="lift", arch=arch, dataset=str(ds), out=str(out / arch),
                                                  epochs=args.epochs, max_seconds=args.max_train_seconds),
                         args.set)
        pcfg = PolicyConfig(**MODEL_SIZES[args.size])
        t_train = time.perf_counter()
        summary = train.train(tcfg, pcfg, progress=lambda r: print(arch, r, flush=True))
        train_s = time.perf_counter() - t_train
        _, pcfg, params = train.load_policy(summary["checkpoint"])
        task = tasks.make("lift", arch=arch)
        cfg = evaluate.EvalConfig(seeds=args.seeds, envs=args.envs, chunk=min(args.chunk, args.seeds * args.envs))
        fn = evaluate.make_eval_fn(task, task.default_params(), pcfg, cfg.chunk)
        t_c = time.perf_counter()
        first = evaluate.evaluate(task, pcfg, params, cfg, eval_fn=fn)  # includes compilation
        compile_and_run = time.perf_counter() - t_c
        result = evaluate.evaluate(task, pcfg, params, cfg, eval_fn=fn)
        # On CPU the two calls agree bitwise. On a GPU they need not: MJX's scatter-adds run as atomics in
        # no fixed order, and contact dynamics amplify the rounding (seen on an H100, 2026-12-12). Report it.
        result["repeat_agreement"] = float(np.mean(np.asarray(result["per_env_success"])
                                                   == np.asarray(first["per_env_success"])))
        result["repeat_mean"] = first["mean"]
        epoch_s = [r["seconds"] for r in summary["history"]]
        result.update(epochs=summary["epochs"], stopped_early=summary["stopped_early"],
                      stopped_on_time=summary["stopped_on_time"],
                      train_seconds=round(train_s, 1), median_epoch_seconds=float(sorted(epoch_s)[len(epoch_s) // 2]),
                      eval_compile_seconds=round(compile_and_run - result["seconds"], 1))
        rows.append(result)
        runs[arch] = {"train": dataclasses.asdict(tcfg), "policy": dataclasses.asdict(pcfg),
                      "history": summary["history"]}
        print(evaluate.format_table([result]), flush=True)
        write_results(out, rows, runs, {t: json.loads((d / "manifest.json").read_text()) for t, d in datasets.items()},
                      t0)


if __name__ == "__main__":
    main()
