"""The ``wavejax`` command: argument parsing and printing over ``wavejax.api``.

``import wavejax`` (this module's package) sets XLA's CPU flags before jax is imported (``wavejax.env``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import jax

import wavejax
from wavejax import (api, architectures, collect as collect_lib, config as config_lib, data, env, evaluate,
                     io as wio, physics, scan as scan_lib, sweep as sweep_lib, tasks, train)
from wavejax.config import TrainConfig
from wavejax.policy import PolicyConfig

#: how long an interrupted process waits for a file being written to be whole [s]
INTERRUPT_GRACE = 1.0
#: the interrupt watcher's socket pair, kept for the life of the process (the wakeup fd must stay open)
_WAKEUP: list = []


# --- printing -----------------------------------------------------------------------------------------

def _collect_progress(target: int):
    def show(kept, attempted, seconds):
        bar = int(30 * kept / max(target, 1))
        print(f"\r[{'#' * bar}{'.' * (30 - bar)}] kept {kept}/{target}  attempted {attempted}  {seconds:6.1f} s",
              end="", flush=True)
    return show


def _print_row(row):
    parts = [f"epoch {row['epoch']:5d}", f"loss {row['loss']:.4f}"]
    if "val_loss" in row:
        parts.append(f"val {row['val_loss']:.4f}")
    parts += [f"lr {row['lr']:.2e}", f"{row['seconds']:.2f} s"]
    if "rollout_success" in row:
        parts.append(f"rollout success {row['rollout_success']:.2f} (NaN {row['rollout_nan']})")
    print("  ".join(parts), flush=True)


class EvalProgress:
    """Prints an evaluation's phases: when it compiled, then a line that updates (at most twice a second)
    with the policy step reached, the episodes done and an estimate of the time left."""

    def __init__(self, rollouts: int, horizon: int):
        self.rollouts, self.horizon = rollouts, horizon
        self.t0 = self.shown = time.perf_counter()
        self.lock = threading.Lock()
        self.done: dict[int, int] = {}

    def __call__(self, event, *values):
        with self.lock:
            now = time.perf_counter()
            if event == "compiled":
                print(f"  compiled in {values[0]:.0f} s; running {self.rollouts} rollouts", flush=True)
                self.t0 = self.shown = now
                return
            step, done, batch = values
            self.done[batch] = max(self.done.get(batch, 0), done) if step > 1 else done
            if now - self.shown < 0.5:
                return
            self.shown = now
            elapsed = now - self.t0
            frac = min(1.0, step / self.horizon)
            eta = f", at most {elapsed * (1 / frac - 1):.0f} s left in this chunk" if frac < 1 else ""
            print(f"\r  policy step {step}/{self.horizon}, {elapsed:.0f} s{eta}   ", end="", flush=True)

    def close(self):
        print("\r" + " " * 70 + "\r", end="", flush=True)


def _backend_name(backend: str) -> str:
    return "mujoco C" if backend == "c" else "MJX"


def _where() -> str:
    devices = jax.local_devices()
    return f"{len(devices)} {devices[0].platform.upper()} device{'s' if len(devices) > 1 else ''}"


# --- parsing helpers ----------------------------------------------------------------------------------

def _train_configs(args) -> tuple[TrainConfig, PolicyConfig]:
    architectures.get(args.arch)
    tcfg, pcfg = api.train_configs(args.task, args.dataset, args.out, args.arch, args.size,
                                   physics=_physics(args))
    return config_lib.override(tcfg, args.set, "--set"), config_lib.override(pcfg, args.policy, "--policy")


def _physics(args) -> dict | None:
    return tasks.parse_physics(args.physics) if args.physics else None


# --- the verbs ----------------------------------------------------------------------------------------

def cmd_collect(args) -> int:
    if args.chunk and args.batch % args.chunk:
        raise ValueError(f"--batch = {args.batch} must be a multiple of --chunk = {args.chunk}")
    tasks.entry(args.task, "task")
    api.check_dataset_out(args.out, args.force)
    backend = physics.resolve(args.backend)
    print(f"collecting {args.demos} {args.task} demonstrations by wave teleoperation (slave "
          f"{architectures.get(args.arch).controller}, batch {args.batch}, physics in {_backend_name(backend)}, "
          f"{_where()}); the first batch compiles first", flush=True)
    manifest, stats = api.collect_demos(args.task, args.demos, args.out, arch=args.arch, backend=backend,
                                        seed=args.seed, batch=args.batch, chunk=args.chunk, horizon=args.horizon,
                                        physics=_physics(args), force=args.force,
                                        progress=_collect_progress(args.demos))
    print()
    if stats.kept == 0:
        print("no successful demonstration; nothing written", file=sys.stderr)
        return 1
    summary = {"demos_kept": stats.kept, "operator_success_rate": round(stats.success_rate, 4),
               "attempted": stats.attempted, "nan_episodes": stats.nan, "seconds": round(stats.seconds, 1),
               "mean_length_steps": manifest["mean_length_steps"], "out": str(args.out)}
    print(json.dumps(summary, indent=2))
    return 0 if stats.kept >= args.demos else 2


def cmd_replay(args) -> int:
    arrays, manifest = data.load(args.dataset)
    n = min(args.demos or len(arrays["length"]), len(arrays["length"]))
    task = tasks.make(manifest["task"], arch=manifest.get("arch", "WA"), horizon=manifest.get("horizon"),
                      physics=manifest.get("physics") or None, backend=args.backend)
    print(f"replaying {n} of {len(arrays['length'])} {manifest['task']} demonstrations (collected in "
          f"{_backend_name(manifest.get('backend', 'mjx'))}) open loop in {_backend_name(task.backend)}", flush=True)
    r = collect_lib.replay(task, arrays, n)
    print(json.dumps(r, indent=2))
    return 0


def cmd_train(args) -> int:
    tcfg, pcfg = _train_configs(args)
    wio.check_output_dir(tcfg.out, "--out")
    n, local = train.data_devices(tcfg), len(jax.local_devices())
    hint = " (the most that divide it; --set devices=N to choose)" if n < local and not tcfg.schedule.devices else ""
    print(f"training {tcfg.arch} on {tcfg.task} from {tcfg.data.dataset} -> {tcfg.out}; batch {tcfg.schedule.batch} "
          f"split over {n} of {local} local devices{hint}", flush=True)
    summary = train.train(tcfg, pcfg, resume=not args.fresh, progress=_print_row, backend=args.backend)
    print(f"done after {summary['epochs']} epochs ({summary['steps_per_epoch']} steps each); "
          f"checkpoint {summary['checkpoint']}")
    return 0


def cmd_evaluate(args) -> int:
    if args.json:
        wio.check_output_file(args.json, "--json")
    tcfg, _, _ = api.load_policy(args.checkpoint)
    backend = physics.resolve(args.backend)
    print(f"evaluating {args.checkpoint} ({tcfg.task} {tcfg.arch}): {args.seeds} seeds x {args.envs} environments, "
          f"physics in {_backend_name(backend)}, {_where()}; compiling, then running", flush=True)
    task = tasks.make(tcfg.task, arch=tcfg.arch)
    progress = EvalProgress(args.seeds * args.envs, task.horizon)
    result = api.evaluate_checkpoint(args.checkpoint, args.seeds, args.envs, backend=backend,
                                     physics=_physics(args), chunk=args.chunk, json=args.json, progress=progress)
    progress.close()
    print(evaluate.format_table([result]))
    if args.json:
        print(f"wrote {args.json}")
    return 0


def _quickstart_config(args) -> dict:
    """What the quickstart's data and checkpoints depend on: reused only where it matches."""
    return {"demos": args.demos, "seed": args.seed, "epochs": args.epochs, "attention": args.attention,
            "batch": args.batch, "passes": args.passes, "lr": args.lr, "physics": _physics(args) or {},
            "demos_batch": args.demos_batch}


def cmd_quickstart(args) -> int:
    """Collect a small Lift dataset, train a small policy, evaluate it with the paper's protocol."""
    root = wio.check_output_dir(args.out, "--out")
    backend = physics.resolve(args.backend)
    config = _quickstart_config(args)
    stamp = root / "quickstart.json"
    if stamp.is_file() and not args.fresh:
        have = json.loads(stamp.read_text()).get("config", {})
        differ = sorted(k for k in set(config) | set(have) if config.get(k) != have.get(k))
        if differ:
            raise ValueError(f"--out = {str(root)!r} holds a quickstart run made with other settings "
                             f"({', '.join(f'{k}: {have.get(k)!r} there, {config.get(k)!r} now' for k in differ)}); "
                             "pass --fresh to start it again, or choose another --out")
    if args.fresh:
        for name in ["quickstart.json", *(f"eval_{a}.json" for a in args.arch)]:
            (root / name).unlink(missing_ok=True)
    root.mkdir(parents=True, exist_ok=True)
    wio.write_json(stamp, {"config": config})
    physics_opts = _physics(args)
    t_start = time.perf_counter()
    rows, datasets, trained, written = [], {}, {}, []
    tag = "" if args.attention == "window" else f"_{args.attention}"  # its own run folders in the same --out
    print(f"quickstart on {_where()}, physics in {_backend_name(backend)}: results in {root}", flush=True)
    for arch in args.arch:
        # One dataset per slave controller: the impedance one serves MA, WA and WA_INT; WA_OSC gets its own.
        teleop_arch = architectures.teleop_arch(arch)
        ds = root / ("data" if teleop_arch == "WA" else f"data_{teleop_arch}")
        if teleop_arch in datasets:
            ds = datasets[teleop_arch]
        elif (ds / "manifest.json").is_file() and not args.fresh:
            print(f"[1/3] reusing the dataset in {ds} (same settings)")
        else:
            print(f"[1/3] collecting {args.demos} Lift demonstrations (slave "
                  f"{architectures.get(teleop_arch).controller}); the first batch compiles first", flush=True)
            api.collect_demos("lift", args.demos, ds, arch=teleop_arch, backend=backend, seed=args.seed,
                              batch=args.demos_batch, physics=physics_opts, force=True,
                              progress=_collect_progress(args.demos))
            print()
        datasets[teleop_arch] = ds
        twin = next((a for a in trained if architectures.same_training(a, arch)), None)
        if twin is not None:  # WA_INT learns exactly what WA does: evaluate that training as this arch
            print(f"[2/3] {arch} learns what {twin} learned (same demonstrations, observation and label); "
                  f"evaluating {twin}'s checkpoint executed as {arch}")
            ckpt = trained[twin]
        else:
            stream = args.attention == "stream"
            tcfg, pcfg = api.train_configs(
                "lift", ds, root / f"{arch}{tag}", arch, "cpu", policy={"attention": args.attention},
                epochs=args.epochs, eval_every=args.epochs, eval_envs=0, lr_max=args.lr, lr_min=args.lr / 10,
                period_epochs=max(args.epochs, 1), batch=(8 if stream else 128) if args.batch is None else args.batch,
                passes=(10.0 if stream else 1.0) if args.passes is None else args.passes, seed=args.seed)
            print(f"[2/3] training {arch}: {args.epochs} epochs, small transformer {tasks.CPU_SIZE}"
                  + (", stream attention" if stream else "") + "; the first epoch compiles first", flush=True)
            every = max(1, args.epochs // 10)
            summary = train.train(tcfg, pcfg, resume=not args.fresh, backend=backend,
                                  progress=lambda r: _print_row(r) if r["epoch"] % every == 0 else None)
            ckpt = trained[arch] = summary["checkpoint"]
        out_json = root / f"eval_{arch}{tag}.json"
        print(f"[3/3] evaluating {arch}: {args.seeds} seeds x {args.envs} environments; compiling, then running",
              flush=True)
        progress = EvalProgress(args.seeds * args.envs, tasks.make("lift", arch=arch).horizon)
        result = api.evaluate_checkpoint(ckpt, args.seeds, args.envs, backend=backend, arch=arch,
                                         physics=physics_opts, chunk=args.chunk, json=out_json, progress=progress)
        progress.close()
        rows.append(result)
        written += [ckpt, out_json]
        print(evaluate.format_table([result]), flush=True)
    if len(rows) > 1:
        print()
        print(evaluate.format_table(rows))
    print(f"total {time.perf_counter() - t_start:.0f} s on {_where()}, physics in {_backend_name(backend)}")
    print("wrote: " + ", ".join(str(p) for p in [*datasets.values(), *written]))
    return 0


def cmd_sweep(args) -> int:
    wio.check_output_dir(args.out, "--out")
    backend = physics.resolve(args.backend)
    cfg = sweep_lib.SweepConfig(axes=tuple(sweep_lib.parse_axis(a) for a in args.axis or []), seeds=args.seeds,
                                envs=args.envs, chunk=args.chunk, horizon=args.horizon)
    print(f"sweeping {len(cfg.points)} grid points x {cfg.seeds} seeds x {cfg.envs} environments over "
          f"{len(args.checkpoints)} checkpoint(s), physics in {_backend_name(backend)}, {_where()}", flush=True)
    printers = []

    def step_progress(rollouts, horizon):
        printers.append(EvalProgress(rollouts, horizon))
        return printers[-1]

    def group_done(r):
        if printers:
            printers[-1].close()
        print(f"  {r['arch']}: {r['points']} points, {r['rollouts']} rollouts, compile {r['compile_seconds']} s, "
              f"run {r['seconds']} s", flush=True)

    result = sweep_lib.sweep_checkpoints(args.checkpoints, cfg, backend=backend, progress=group_done,
                                         step_progress=step_progress)
    meta = {"command": "wavejax " + " ".join(args.argv), "device": str(jax.devices()[0]), "backend": backend,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S")}
    paths = sweep_lib.save(args.out, result, meta)
    print(sweep_lib.to_csv(result["rows"]), end="")
    if args.plot:
        paths["plot"] = sweep_lib.plot(result["rows"], result["axes"], Path(args.out) / "sweep.png", args.title)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def cmd_scan(args) -> int:
    """Train several members at once (one vmapped program), evaluate each, write the table."""
    tcfg, pcfg = _train_configs(args)
    wio.check_output_dir(args.out, "--out")
    backend = physics.resolve(args.backend)
    members = scan_lib.grid_members(tcfg, [scan_lib.parse_hyper(h) for h in args.hyper or []], args.lr_min_ratio)
    scan_lib.scan_members(tcfg, pcfg, members)  # every member's configs are valid before anything runs
    eval_cfg = None
    axes = tuple(sweep_lib.parse_axis(a) for a in args.axis or [])
    if args.envs:
        if "checkpoint" in (name for name, _ in axes):
            raise ValueError("--axis checkpoint: a scan's members are its checkpoint axis")
        eval_cfg = sweep_lib.SweepConfig(axes=axes, seeds=args.seeds, envs=args.envs, chunk=args.chunk,
                                         horizon=args.horizon)
        total = len(members) * len(eval_cfg.points) * eval_cfg.seeds * eval_cfg.envs
        if args.chunk and total % min(args.chunk, total):
            raise ValueError(f"--chunk = {args.chunk} must divide members x points x seeds x envs = "
                             f"{len(members)} x {len(eval_cfg.points)} x {eval_cfg.seeds} x {eval_cfg.envs} "
                             f"= {total}")
        sweep_lib.make_grid(tasks.make(tcfg.task, arch=tcfg.arch), eval_cfg, checkpoints=len(members))
    elif axes:
        raise ValueError("--axis needs rollouts: --envs >= 1")
    else:
        tcfg = config_lib.replace(tcfg, eval_envs=0)
    print(f"scanning {len(members)} {tcfg.arch} member(s) on {tcfg.task} from {tcfg.data.dataset} -> {tcfg.out}: "
          f"{tcfg.schedule.epochs} epochs on {_where()}, rollouts in {_backend_name(backend)}", flush=True)
    t_start = time.perf_counter()
    clock = [t_start]

    def progress(row):
        now = time.perf_counter()
        parts = [f"epoch {row['epoch']:5d}/{tcfg.schedule.epochs}", "loss " + " ".join(f"{x:.4f}" for x in row["loss"])]
        if "val_loss" in row:
            parts.append("val " + " ".join(f"{x:.4f}" for x in row["val_loss"]))
        print("  ".join(parts + [f"{now - clock[0]:.2f} s"]), flush=True)
        clock[0] = now

    if eval_cfg is not None:
        print(f"then {len(members) * len(eval_cfg.points) * eval_cfg.seeds * eval_cfg.envs} rollouts: "
              f"{len(eval_cfg.points)} grid point(s) x {eval_cfg.seeds} seeds x {eval_cfg.envs} environments "
              "per member", flush=True)
    result = scan_lib.scan(tcfg, pcfg, members, eval_cfg=eval_cfg, progress=progress, backend=backend)
    rows = scan_lib.rows(result, eval_cfg)
    report = {"command": "wavejax " + " ".join(args.argv), "device": str(jax.devices()[0]), "backend": backend,
              "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "train": dataclasses.asdict(tcfg),
              "policy": dataclasses.asdict(result["policy_config"]),
              "evaluation": sweep_lib.config_dict(eval_cfg) if eval_cfg else None, "members": rows,
              "history": result["history"], "steps_per_epoch": result["steps_per_epoch"],
              "train_seconds": result["seconds"], "total_seconds": round(time.perf_counter() - t_start, 2)}
    out = Path(args.out)
    paths = {"json": out / "scan.json", "csv": out / "scan.csv"}
    wio.write_json(paths["json"], report)
    wio.write_text(paths["csv"], scan_lib.to_csv(rows))
    print(scan_lib.format_table(rows))
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


# --- the parser ---------------------------------------------------------------------------------------

def _int_at_least(name, low):
    """An argparse type: an integer >= ``low``, with an error naming the option, the value and the bound."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{name} = {value}; must be >= {low}")
        return value
    return parse


def _positive(name):
    return _int_at_least(name, 1)


def _nonnegative(name):
    return _int_at_least(name, 0)


def _add_physics(p, what: str) -> None:
    p.add_argument("--physics", nargs="+", default=None, metavar="KEY=VALUE",
                   help=f"constraint-solver overrides of the scene ({', '.join(tasks.PHYSICS_OPTIONS)}) {what}, "
                        "e.g. iterations=4 ls_iterations=4 (docs/performance.md measures their accuracy)")


def _add_backend(p) -> None:
    p.add_argument("--backend", default="auto", choices=physics.CHOICES,
                   help="where the physics runs: mjx (pure JAX, any device), c (mujoco C on the CPU's cores), or "
                        "auto: c where JAX's default device is a CPU, mjx on a GPU")


def _add_common(p) -> None:
    p.add_argument("--no-cache", action="store_true",
                   help=f"do not use JAX's persistent compilation cache (${env.CACHE_ENV}, default "
                        "~/.cache/wavejax/jax), which lets a second run skip compiling")


def _add_train_args(p, out_default: str) -> None:
    p.add_argument("--task", default="lift", choices=sorted(tasks.REGISTRY), help="the task")
    p.add_argument("--arch", default="WA", choices=sorted(architectures.ARCHITECTURES), help="the architecture")
    p.add_argument("--dataset", default="data/lift", help="dataset folder written by `wavejax collect`")
    p.add_argument("--out", default=out_default, help="run folder for checkpoints")
    p.add_argument("--size", default="cpu", choices=tasks.SIZES,
                   help="model size: cpu (trains on a laptop in minutes) or paper (the task's size in the paper)")
    p.add_argument("--policy", action="append", metavar="FIELD=VALUE",
                   help="override a PolicyConfig field (layers, heads, embed, hidden, context, attention, ...)")


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(prog="wavejax", description="Wave-variable imitation learning for the "
                                     "Franka Panda: collect, train, evaluate, sweep and scan.")
    parser.add_argument("--version", action="version", version=f"wavejax {wavejax.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="VERB")

    p = sub.add_parser("quickstart", help="collect, train and evaluate on Lift, small enough for a CPU",
                       formatter_class=fmt)
    p.add_argument("--out", default="runs/quickstart", help="folder for the dataset, checkpoints and results")
    p.add_argument("--arch", nargs="+", default=["MA"], choices=sorted(architectures.ARCHITECTURES),
                   help="architectures to train and evaluate, in turn")
    p.add_argument("--demos", type=_positive("--demos"), default=200, help="teleoperated demonstrations to keep")
    p.add_argument("--demos-batch", type=_positive("--demos-batch"), default=64,
                   help="episodes collected per compiled call")
    p.add_argument("--epochs", type=_positive("--epochs"), default=10, help="training epochs")
    p.add_argument("--attention", default="window", choices=("window", "stream"),
                   help="the policy's attention: the paper's window, or the cached stream variant")
    p.add_argument("--batch", type=_positive("--batch"), default=None,
                   help="training examples per step (None: 128 windows; 8 demonstrations with --attention stream)")
    p.add_argument("--passes", type=float, default=None,
                   help="passes over the training examples per epoch (None: 1; 10 with --attention stream)")
    p.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (cosine to a tenth of it)")
    p.add_argument("--seeds", type=_positive("--seeds"), default=10, help="evaluation seeds")
    p.add_argument("--envs", type=_positive("--envs"), default=50, help="fixed environments per seed")
    p.add_argument("--chunk", type=_positive("--chunk"), default=None,
                   help="evaluation rollouts run at once (None: the backend's default)")
    p.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and of training")
    p.add_argument("--fresh", action="store_true",
                   help="start again: collect, train and evaluate anew instead of reusing what --out holds")
    _add_backend(p)
    _add_physics(p, "for collection, training and evaluation")
    _add_common(p)
    p.set_defaults(func=cmd_quickstart)

    p = sub.add_parser("collect", help="collect wave-teleoperated demonstrations with a scripted operator",
                       formatter_class=fmt)
    p.add_argument("task", choices=sorted(tasks.REGISTRY), help="the task")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--demos", type=_positive("--demos"), default=200, help="successful demonstrations to keep")
    p.add_argument("--force", action="store_true", help="replace a dataset that --out already holds")
    p.add_argument("--seed", type=int, default=0, help="episode i runs from fold_in(key(seed), i)")
    p.add_argument("--batch", type=_positive("--batch"), default=64, help="episodes simulated per compiled call")
    p.add_argument("--chunk", type=_positive("--chunk"), default=None,
                   help="episodes run at once inside a batch (None: the backend's default)")
    p.add_argument("--horizon", type=_positive("--horizon"), default=None,
                   help="policy steps per episode (None: the task's)")
    p.add_argument("--arch", default="WA", choices=sorted(a for a, x in architectures.ARCHITECTURES.items()
                                                   if x.controller in architectures.WAVE_CONTROLLERS),
                   help="whose slave controller the robot runs while teleoperated: WA (impedance; its "
                        "demonstrations serve MA, WA and WA_INT), WA_OSC or WA_FORCE")
    _add_backend(p)
    _add_physics(p, "to collect with (recorded in the manifest; training takes it up)")
    _add_common(p)
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("replay", help="replay a dataset's demonstrations open loop and report how they end",
                       formatter_class=fmt)
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--demos", type=_positive("--demos"), default=None, help="how many to replay (None: all)")
    _add_backend(p)
    _add_common(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("train", help="behaviour cloning from a dataset", formatter_class=fmt)
    _add_train_args(p, "runs/lift")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a TrainConfig field by its name or path (epochs, batch, lr_max, weight_decay, "
                        "eval_envs, optim.clip_norm, ...)")
    p.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint instead of resuming")
    _add_backend(p)
    _add_physics(p, "for the training rollouts (None: the dataset's; sets TrainConfig.evaluation.physics)")
    _add_common(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="the paper's protocol: seeds x fixed environments", formatter_class=fmt)
    p.add_argument("checkpoint", help="a checkpoint file written by `wavejax train`")
    p.add_argument("--seeds", type=_positive("--seeds"), default=10, help="seeds, each a set of fixed environments")
    p.add_argument("--envs", type=_positive("--envs"), default=50, help="environments per seed")
    p.add_argument("--chunk", type=_positive("--chunk"), default=None,
                   help="rollouts run at once (None: the backend's default)")
    p.add_argument("--json", default=None, help="also write the result to this file")
    _add_backend(p)
    _add_physics(p, "to evaluate with (None: the checkpoint's TrainConfig.evaluation.physics)")
    _add_common(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("sweep", help="evaluate checkpoints over a grid of gains, ranges, latency, interpolation",
                       formatter_class=fmt)
    p.add_argument("checkpoints", nargs="+", help="checkpoint files (those of one arch and size are stacked)")
    p.add_argument("--axis", action="append", metavar="NAME=V1,V2",
                   help="a grid axis: gains.<field>|gains.b|gains.k, ranges.<field>, latency, interpolate; "
                        "vector values as a:b")
    p.add_argument("--out", required=True, help="folder for sweep.csv, sweep.json (and sweep.png)")
    p.add_argument("--seeds", type=_positive("--seeds"), default=10, help="seeds per grid point")
    p.add_argument("--envs", type=_positive("--envs"), default=50, help="environments per seed")
    p.add_argument("--chunk", type=_positive("--chunk"), default=None,
                   help="rollouts run at once (None: the backend's default)")
    p.add_argument("--horizon", type=_positive("--horizon"), default=None,
                   help="policy steps per episode (None: the task's)")
    p.add_argument("--plot", action="store_true", help="also plot (needs matplotlib: the plot extra)")
    p.add_argument("--title", default=None, help="plot title")
    _add_backend(p)
    _add_common(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("scan", help="train several members at once over seeds, learning rates, weight decay and "
                                    "dropout; evaluate and tabulate them", formatter_class=fmt,
                       description="Train the members of a hyperparameter scan as one vmapped program, evaluate "
                                   "each member's rollout success with one sweep over the stacked members, and "
                                   "write OUT/scan.json, OUT/scan.csv and OUT/member_<i>/last.ckpt.")
    _add_train_args(p, "runs/lift_scan")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a TrainConfig field by its name or path (epochs, batch, lr_max, weight_decay, "
                        "eval_envs, optim.clip_norm, ...); a scan runs all its epochs: no early stop")
    p.add_argument("--hyper", action="append", metavar="FIELD=V1,V2",
                   help=f"a scanned hyperparameter ({', '.join(scan_lib.SCAN_FIELDS)}); the members are the "
                        "product of all --hyper axes")
    p.add_argument("--lr-min-ratio", type=float, default=None, metavar="R",
                   help="each member's lr_min = R x its lr_max")
    p.add_argument("--axis", action="append", metavar="NAME=V1,V2",
                   help="an evaluation grid axis, as for `wavejax sweep`; success is then also reported per point")
    p.add_argument("--seeds", type=_positive("--seeds"), default=1, help="evaluation seeds")
    p.add_argument("--envs", type=_nonnegative("--envs"), default=10,
                   help="evaluation environments per seed (0: no rollouts)")
    p.add_argument("--chunk", type=_positive("--chunk"), default=None,
                   help="rollouts run at once (None: the backend's default)")
    p.add_argument("--horizon", type=_positive("--horizon"), default=None,
                   help="rollout policy steps (None: the task's)")
    _add_backend(p)
    _add_physics(p, "for the rollouts (None: the dataset's; sets TrainConfig.evaluation.physics)")
    _add_common(p)
    p.set_defaults(func=cmd_scan)
    return parser


# --- the entry point ----------------------------------------------------------------------------------

def _exit_promptly_on_interrupt() -> None:
    """Make Ctrl-C end the process within about a second, even while XLA compiles (a long call into C++
    during which Python runs no handler): CPython's C-level handler writes the signal to a wakeup socket
    at once, and a thread watching it lets any file being written finish (at most
    :data:`INTERRUPT_GRACE`), removes unfinished temporary files, prints one line and exits with 130."""
    if threading.current_thread() is not threading.main_thread():
        return
    recv, send = socket.socketpair()
    _WAKEUP[:] = [recv, send]
    send.setblocking(False)
    signal.set_wakeup_fd(send.fileno(), warn_on_full_buffer=False)

    def watch():
        while True:
            try:
                got = recv.recv(64)
            except OSError:
                return
            if not got:      # the socket closed: the process is ending
                return
            if signal.SIGINT in got:
                break
        deadline = time.monotonic() + INTERRUPT_GRACE
        while wio.IN_PROGRESS and time.monotonic() < deadline:
            time.sleep(0.02)
        for tmp in list(wio.IN_PROGRESS):
            try:
                os.unlink(tmp)
            except OSError:
                pass
        print("\nwavejax: interrupted", file=sys.stderr, flush=True)
        os._exit(130)

    threading.Thread(target=watch, name="wavejax-interrupt", daemon=True).start()


def main(argv=None) -> int:
    """The command's entry point; ``argv`` (the process's arguments if None) lets tests call it in-process,
    and then Ctrl-C is left to the caller."""
    if argv is None:
        _exit_promptly_on_interrupt()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    if not args.no_cache:
        env.enable_cache()
    try:
        return args.func(args)
    except ValueError as e:  # configuration, dataset and checkpoint errors name the bad field
        print(f"wavejax: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nwavejax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
