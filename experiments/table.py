"""Reproduce a row of the paper's Tables I-III: collect demos, train MA / WA / WA_OSC / WA_INT, evaluate 50 x 10.

    python experiments/table.py --task lift --out runs/table_lift [--demos 200] [--size paper|cpu] [--epochs 500]
        [--archs MA WA WA_OSC WA_INT] [--dataset DIR] [--osc-dataset DIR] [--max-train-seconds S]
        [--checkpoint best|last] [--repeat] [--backend auto|mjx|c] [--set FIELD=VALUE ...]
    python experiments/table.py --combine runs/a runs/b ... --out runs/table_lift

Architectures may run in separate processes (one ``--archs`` each, sharing one ``--dataset``), which on a GPU
machine lets their compilations use the host's cores in parallel; ``--combine`` then joins their results.

Writes ``<out>/results.json`` and ``<out>/results.md`` (the table beside the paper's row, with the command,
configs, device and date). The defaults are the paper's sizes and protocol (``tasks.REGISTRY``: its
demonstration counts and success thresholds; its results are ``results/paper/paper.json``); on a CPU use
``--size cpu``, fewer demos and epochs,
and a smaller protocol (``--seeds``, ``--envs``). The evaluated checkpoint is the one whose in-training
rollouts succeeded most often (``best``; ``--set eval_every=N`` sets how often they run). Collection,
training's rollouts and evaluation run on ``--backend`` (``wavejax.physics``; auto: mujoco C on a CPU, MJX
on a GPU).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

# first: importing wavejax sets XLA's flags (wavejax.env), before jax
from wavejax import (api, architectures, checkpoint, collect, config, evaluate, io as wio, physics as physics_lib,
                     rollout, tasks, train)
from wavejax.config import TrainConfig, load_policy
import jax  # noqa: E402
import numpy as np  # noqa: E402

NAN = float("nan")
#: The paper's success rates, transcribed from its Tables I-III.
PAPER_JSON = Path(__file__).resolve().parents[1] / "results" / "paper" / "paper.json"


def paper_rows(path: Path = PAPER_JSON) -> dict:
    """``{(task, demonstrations): {architecture: (mean, sd)}}`` of ``paper.json`` (sd NaN where the paper
    gives none)."""
    rows = json.loads(path.read_text())["rows"]
    return {(r["task"], r["demos"]): {a: (v["mean"], NAN if v["sd"] is None else v["sd"])
                                      for a, v in r.items() if isinstance(v, dict)}
            for r in rows.values()}


PAPER = paper_rows()
#: The demonstrations collected by default: the most the paper reports for the task.
DEFAULT_DEMOS = {name: max(e.paper_demos) for name, e in tasks.REGISTRY.items()}


def parse_set(pairs) -> dict:
    """``--set FIELD=VALUE`` pairs as TrainConfig fields by path (``wavejax.config.parse_overrides``)."""
    try:
        return config.parse_overrides(TrainConfig(), pairs, "--set")
    except ValueError as e:
        raise SystemExit(str(e)) from None


def paper_row(task: str, demos: int) -> tuple[str, dict]:
    """The paper's row for ``task`` with the nearest demonstration count it reports (and that count)."""
    counts = [n for t, n in PAPER if t == task]
    n = min(counts, key=lambda c: abs(c - demos))
    return f"{task} ({n} demos)", PAPER[(task, n)]


def write_results(out: Path, rows, runs, manifests, t0, task: str, demos: int, backend: str):
    meta = {"command": " ".join(["python"] + sys.argv), "device": str(jax.devices()[0]), "task": task,
            "demos": demos, "backend": backend,
            "date": time.strftime("%Y-%m-%d"), "total_seconds": round(time.perf_counter() - t0, 1),
            "datasets": {t: {k: m.get(k) for k in ("kept", "attempted", "seconds", "loop", "controller", "sha256")}
                         for t, m in manifests.items()}}
    _write(out, meta, rows, runs)


def _write(out: Path, meta, rows, runs):
    wio.write_json(out / "results.json", {"meta": meta, "rows": rows, "runs": runs})
    name, paper = paper_row(meta.get("task", "lift"), meta.get("demos", 200))
    lines = [f"# {meta.get('task', 'lift')}, {meta.get('demos', 200)} demos — {meta['date']} on {meta['device']}",
             "", f"Command: `{meta['command']}`", "", f"Paper: its row {name} (Tables I-III).", "",
             "| arch | ours mean ± sd | paper mean ± sd | NaN | epochs | stop | checkpoint (epoch) | median s/epoch "
             "| eval s | eval compile s | repeat agrees |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        pm, ps = paper.get(r["arch"], (NAN, NAN))
        stop = "threshold" if r.get("stopped_early") else "time" if r.get("stopped_on_time") else "epochs"
        lines.append(f"| {r['arch']} | {r['mean']:.3f} ± {r['sd']:.3f} | {pm:.3f} ± {ps:.3f} | {r['nan_episodes']} | "
                     f"{r['epochs']} | {stop} | {r.get('checkpoint_kind', 'last')} ({r.get('checkpoint_epoch', r['epochs'])}) | "
                     f"{r['median_epoch_seconds']:.2f} | {r['seconds']:.1f} | "
                     f"{r.get('eval_compile_seconds', NAN):.1f} | {r.get('repeat_agreement', NAN):.3f} |")
    wio.write_text(out / "results.md", "\n".join(lines) + "\n")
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


def wait_for_training(run: Path, timeout: float = 3600.0) -> dict:
    """The summary another process writes to ``run/trained.json`` once its training ends."""
    t0 = time.perf_counter()
    while not (run / "trained.json").is_file():
        if time.perf_counter() - t0 > timeout:
            raise TimeoutError(f"no {run / 'trained.json'} after {timeout:.0f} s")
        time.sleep(2.0)
    return json.loads((run / "trained.json").read_text())


def wait_for_first_checkpoint(run: Path, timeout: float = 3600.0) -> Path | None:
    """``run/last.ckpt`` once another process's training has written one; None if it ended without
    (then ``run/trained.json`` names what to evaluate)."""
    t0 = time.perf_counter()
    while not (run / "last.ckpt").is_file():
        if (run / "trained.json").is_file():
            return None
        if time.perf_counter() - t0 > timeout:
            raise TimeoutError(f"no {run / 'last.ckpt'} after {timeout:.0f} s")
        time.sleep(2.0)
    return run / "last.ckpt"


def compile_eval(task, pcfg, params, cfg, keys):
    """The evaluation of ``cfg`` compiled for this policy's shapes; returns (function, seconds)."""
    t = time.perf_counter()
    fn = evaluate.make_eval_fn(task, task.default_params(), pcfg, cfg.chunk).lower(keys, params).compile()
    return fn, time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="lift", choices=sorted(DEFAULT_DEMOS))
    ap.add_argument("--out", help="results folder (default: runs/table_<task>)")
    ap.add_argument("--demos", type=int, help="demonstrations to collect (default: the paper's, 200/500/500)")
    ap.add_argument("--demo-batch", type=int, default=128)
    ap.add_argument("--size", choices=tasks.SIZES, default="paper",
                    help="model size preset: paper (the task's size in the paper) or cpu")
    ap.add_argument("--epochs", type=int, default=500)
    ap.add_argument("--archs", nargs="+", default=["MA", "WA", "WA_OSC", "WA_INT"])
    ap.add_argument("--chunk", type=int, default=None,
                    help="evaluation chunk (default: all rollouts at once on MJX; on mujoco C the backend's, "
                         "rollout.default_chunk: one chunk per XLA device)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--envs", type=int, default=50)
    ap.add_argument("--dataset", help="dataset folder to use or create (default: <out>/data)")
    ap.add_argument("--osc-dataset", help="WA_OSC's dataset, teleoperated through its own slave controller "
                    "(default: <out>/data_WA_OSC)")
    ap.add_argument("--max-train-seconds", type=float, default=0.0, help="wall-clock budget per training (0: none)")
    ap.add_argument("--checkpoint", choices=("best", "last"), default="best",
                    help="evaluate the checkpoint whose in-training rollouts did best, or the last one")
    ap.add_argument("--repeat", action="store_true",
                    help="evaluate twice and report the agreement of the two (GPU nondeterminism)")
    ap.add_argument("--from-run", metavar="DIR",
                    help="train nothing: wait for DIR/trained.json (written by another process's run when its "
                    "training ends) and evaluate that run's checkpoint under each of --archs. WA_INT learns exactly "
                    "what WA does (same demonstrations, observation and label; only execution differs), so this "
                    "evaluates WA's training as WA_INT without repeating it")
    ap.add_argument("--combine", nargs="+", metavar="DIR", help="join results.json of these runs into --out")
    ap.add_argument("--backend", default="auto", choices=physics_lib.CHOICES,
                    help="where the physics runs (wavejax.physics): auto (mujoco C on a CPU, MJX on a GPU), mjx or c")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="override a TrainConfig field, by its name or path (weight_decay, optim.weight_decay)")
    args = ap.parse_args()

    out = Path(args.out or f"runs/table_{args.task}")
    if args.combine:
        combine(args.combine, out)
        return
    demos = args.demos or DEFAULT_DEMOS[args.task]
    backend = physics_lib.resolve(args.backend)
    overrides = parse_set(args.set)
    rollouts = args.seeds * args.envs
    # MJX runs a batch all at once (what a GPU wants); mujoco C one chunk per XLA device
    eval_chunk = min(args.chunk or rollouts, rollouts) if backend == "mjx" else \
        rollout.default_chunk(backend, rollouts, args.chunk)
    demo_chunk = args.demo_batch if backend == "mjx" else None
    t0 = time.perf_counter()
    datasets = {}

    def dataset_for(arch):
        """The impedance-slave dataset (MA, WA, WA_INT) or WA_OSC's own, collected here if missing."""
        teleop = architectures.teleop_arch(arch)
        if teleop not in datasets:
            given = args.dataset if teleop == "WA" else args.osc_dataset
            ds = Path(given) if given else out / ("data" if teleop == "WA" else f"data_{teleop}")
            if not (ds / "manifest.json").is_file():
                _, stats = collect.collect_dataset(ds, args.task, demos, arch=teleop, batch=args.demo_batch,
                                                   chunk=demo_chunk, backend=backend)
                print(f"collected {stats.kept}/{stats.attempted} ({teleop}) in {stats.seconds:.1f} s", flush=True)
            datasets[teleop] = ds
        return datasets[teleop]

    rows, runs = [], {}
    for arch in args.archs:
        task = tasks.make(args.task, arch=arch, backend=backend)
        cfg = evaluate.EvalConfig(seeds=args.seeds, envs=args.envs, chunk=eval_chunk)
        keys = jax.device_put(evaluate.env_keys(cfg.seeds, cfg.envs))
        compiled = None
        if args.from_run:
            # Compile the evaluation for the policy's shapes from the run's first checkpoint while it trains,
            # rather than after (the compile is most of a minute on a GPU host).
            first = wait_for_first_checkpoint(Path(args.from_run))
            if first is not None:
                _, pcfg, params = load_policy(first)
                compiled = (pcfg, *compile_eval(task, pcfg, params, cfg, keys))
            summary = wait_for_training(Path(args.from_run))
            tcfg = config.from_dict(TrainConfig, summary["train"], f"{args.from_run}/trained.json train")
            if not architectures.same_training(tcfg.arch, arch):
                raise ValueError(f"--from-run {args.from_run} trained arch = {tcfg.arch!r}, whose demonstrations, "
                                 f"observation or label differ from {arch!r}'s")
            train_s = summary["train_seconds"]
        else:
            ds = dataset_for(arch)
            # training stops at the task's success threshold (TrainConfig.evaluation.success_threshold None:
            # tasks.REGISTRY)
            fields = dict(epochs=args.epochs, max_seconds=args.max_train_seconds) | overrides
            tcfg, pcfg = api.train_configs(args.task, ds, out / arch, arch, args.size, **fields)
            t_train, started = time.perf_counter(), time.time()
            summary = train.train(tcfg, pcfg, backend=backend,
                                  progress=lambda r: print(arch, time.strftime("%H:%M:%S"), r, flush=True))
            train_s = time.perf_counter() - t_train
            summary = {k: summary[k] for k in ("epochs", "history", "checkpoint", "best_checkpoint", "stopped_early",
                                                "stopped_on_time")}
            summary.update(train=dataclasses.asdict(tcfg), train_seconds=round(train_s, 1),
                           train_wall=[round(started, 1), round(time.time(), 1)])
            wio.write_json(Path(tcfg.out) / "trained.json", summary)
        path = summary["best_checkpoint"] if args.checkpoint == "best" else summary["checkpoint"]
        _, pcfg, params = load_policy(path)
        ckpt_epoch = int(checkpoint.load(path)["metadata"]["epoch"])
        eval_started = time.time()
        if compiled is not None and compiled[0] == pcfg:
            _, fn, compile_s = compiled
        else:
            fn, compile_s = compile_eval(task, pcfg, params, cfg, keys)
        result = evaluate.evaluate(task, pcfg, params, cfg, eval_fn=fn)
        if args.repeat:
            # On CPU two calls agree bitwise. On a GPU they need not: MJX's scatter-adds run as atomics in no
            # fixed order, and contact dynamics amplify the rounding (seen on an H100). Report it.
            again = evaluate.evaluate(task, pcfg, params, cfg, eval_fn=fn)
            result["repeat_agreement"] = float(np.mean(np.asarray(again["per_env_success"])
                                                       == np.asarray(result["per_env_success"])))
            result["repeat_mean"] = again["mean"]
        epoch_s = [r["seconds"] for r in summary["history"]]
        result.update(epochs=summary["epochs"], stopped_early=summary["stopped_early"],
                      stopped_on_time=summary["stopped_on_time"], checkpoint_kind=Path(path).stem,
                      checkpoint_epoch=ckpt_epoch, train_seconds=round(train_s, 1),
                      median_epoch_seconds=float(sorted(epoch_s)[len(epoch_s) // 2]),
                      eval_compile_seconds=round(compile_s, 1),
                      # unix times [start, end] of this training and evaluation, to tell which processes
                      # shared the card when
                      train_wall=summary.get("train_wall"), eval_wall=[round(eval_started, 1), round(time.time(), 1)])
        rows.append(result)
        runs[arch] = {"train": dataclasses.asdict(tcfg), "policy": dataclasses.asdict(pcfg),
                      "history": summary["history"], "trained_as": tcfg.arch}
        print(evaluate.format_table([result]), flush=True)
        manifests = {t: json.loads((d / "manifest.json").read_text()) for t, d in datasets.items()}
        if args.from_run:
            manifests[architectures.teleop_arch(tcfg.arch)] = json.loads(
                (Path(tcfg.data.dataset) / "manifest.json").read_text())
        write_results(out, rows, runs, manifests, t0, args.task, demos, backend)


if __name__ == "__main__":
    main()
