"""The ``wavejax`` command: argument parsing and printing over ``wavejax.api``.

``import wavejax`` (this module's package) sets XLA's CPU flags before jax is imported (``wavejax.env``).
"""

from __future__ import annotations

import argparse
import contextlib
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

#: how long an interrupted process waits for a file being written to be whole [s]
INTERRUPT_GRACE = 1.0
#: the interrupt watcher's socket pair, kept for the life of the process (the wakeup fd must stay open)
_WAKEUP: list = []


# --- printing -----------------------------------------------------------------------------------------

def _print_row(row, epochs: int | None = None):
    """A training epoch's line (``epochs``: of how many); a scan's row holds a loss per member."""
    values = lambda x, fmt=".4f": " ".join(format(v, fmt) for v in (x if isinstance(x, list) else [x]))
    parts = [f"epoch {row['epoch']:5d}" + (f"/{epochs}" if epochs else ""), f"loss {values(row['loss'])}"]
    if "val_loss" in row:
        parts.append(f"val {values(row['val_loss'])}")
    parts.append(f"lr {values(row['lr'], '.2e')}")
    parts.append(f"{row['seconds']:.2f} s")
    if "rollout_success" in row:
        parts.append(f"rollout success {row['rollout_success']:.2f} (NaN {row['rollout_nan']})")
    print("  ".join(parts), flush=True)


class EvalProgress:
    """Prints an evaluation's (or a sweep group's) compile time, then a line, updated at most twice a second,
    with the policy step reached and the time left."""

    def __init__(self):
        self.lock = threading.Lock()

    def __call__(self, event, *values):
        with self.lock:
            now = time.perf_counter()
            if event == "compiled":
                seconds, rollouts, self.horizon = values
                print(f"  compiled in {seconds:.0f} s; running {rollouts} rollouts", flush=True)
                self.t0 = self.shown = now
                return
            step = values[0]  # then the episodes done and the batch: not shown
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


# --- shared by the verbs ------------------------------------------------------------------------------

def _train_configs(args):
    """(TrainConfig, PolicyConfig) of the train and scan verbs' options."""
    tcfg, pcfg = api.train_configs(args.task, args.dataset, args.out, args.arch, args.size, physics=args.physics)
    return config_lib.override(tcfg, args.set, "--set"), config_lib.override(pcfg, args.policy, "--policy")


def _sweep_config(args) -> sweep_lib.SweepConfig:
    """The evaluation grid of ``--axis``, ``--seeds``, ``--envs``, ``--chunk`` and ``--horizon``."""
    return sweep_lib.SweepConfig(axes=tuple(sweep_lib.parse_axis(a) for a in args.axis or []), seeds=args.seeds,
                                 envs=args.envs, chunk=args.chunk, horizon=args.horizon)


def _provenance(args) -> dict:
    """Where a written result came from: the command, the device, the physics backend and the time."""
    return {"command": "wavejax " + " ".join(args.argv), "device": str(jax.devices()[0]), "backend": args.backend,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S")}


def _collect(args, task: str, demos: int, out, arch: str, **kwargs):
    """``api.collect_demos`` on the verb's backend and physics, with a bar of the demonstrations kept."""
    def show(kept, attempted, seconds):
        bar = int(30 * kept / max(demos, 1))
        print(f"\r[{'#' * bar}{'.' * (30 - bar)}] kept {kept}/{demos}  attempted {attempted}  {seconds:6.1f} s",
              end="", flush=True)

    result = api.collect_demos(task, demos, out, arch=arch, backend=args.backend, physics=args.physics,
                               progress=show, **kwargs)
    print()
    return result


def _evaluate(args, checkpoint, arch: str, json) -> dict:
    """The protocol on ``checkpoint`` executed as ``arch``, its phases printed as it goes, then its table."""
    progress = EvalProgress()
    result = api.evaluate_checkpoint(checkpoint, args.seeds, args.envs, backend=args.backend, arch=arch,
                                     physics=args.physics, chunk=args.chunk, json=json, progress=progress)
    progress.close()
    print(evaluate.format_table([result]), flush=True)
    return result


# --- the verbs ----------------------------------------------------------------------------------------

def cmd_collect(args) -> int:
    print(f"collecting {args.demos} {args.task} demonstrations by wave teleoperation (slave "
          f"{architectures.get(args.arch).controller}, batch {args.batch}, physics in {_backend_name(args.backend)}, "
          f"{_where()}); the first batch compiles first", flush=True)
    manifest, stats = _collect(args, args.task, args.demos, args.out, args.arch, seed=args.seed, batch=args.batch,
                               chunk=args.chunk, horizon=args.horizon, force=args.force)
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
    print(f"evaluating {args.checkpoint} ({tcfg.task} {tcfg.arch}): {args.seeds} seeds x {args.envs} environments, "
          f"physics in {_backend_name(args.backend)}, {_where()}; compiling, then running", flush=True)
    _evaluate(args, args.checkpoint, tcfg.arch, args.json)
    if args.json:
        print(f"wrote {args.json}")
    return 0


def _quickstart_config(args) -> dict:
    """What the quickstart's data and checkpoints depend on: reused only where it matches."""
    return {"demos": args.demos, "seed": args.seed, "epochs": args.epochs, "attention": args.attention,
            "batch": args.batch, "passes": args.passes, "lr": args.lr, "physics": args.physics or {},
            "demos_batch": args.demos_batch}


def cmd_quickstart(args) -> int:
    """Collect a small Lift dataset, train a small policy, evaluate it with the paper's protocol."""
    root = wio.check_output_dir(args.out, "--out")
    config = _quickstart_config(args)
    stamp = root / "quickstart.json"
    if stamp.is_file() and not args.fresh:
        have = json.loads(stamp.read_text()).get("config", {})
        differ = sorted(k for k in set(config) | set(have) if config.get(k) != have.get(k))
        if differ:
            raise ValueError(f"--out = {str(root)!r} holds a quickstart run made with other settings "
                             f"({', '.join(f'{k}: {have.get(k)!r} there, {config.get(k)!r} now' for k in differ)}); "
                             "pass --fresh to start it again, or choose another --out")
    tag = "" if args.attention == "window" else f"_{args.attention}"  # its own run folders in the same --out
    if args.fresh:
        for arch in args.arch:
            (root / f"eval_{arch}{tag}.json").unlink(missing_ok=True)
    wio.write_json(stamp, {"config": config})  # (the write makes the folder)
    t_start = time.perf_counter()
    rows, datasets, trained, written = [], {}, {}, []
    print(f"quickstart on {_where()}, physics in {_backend_name(args.backend)}: results in {root}", flush=True)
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
            _collect(args, "lift", args.demos, ds, teleop_arch, seed=args.seed, batch=args.demos_batch, force=True)
        datasets[teleop_arch] = ds
        twin = next((a for a in trained if architectures.same_training(a, arch)), None)
        if twin is not None:  # WA_INT learns exactly what WA does: evaluate that training as this arch
            print(f"[2/3] {arch} learns what {twin} learned (same demonstrations, observation and label); "
                  f"evaluating {twin}'s checkpoint executed as {arch}")
            ckpt = trained[twin]
        else:
            stream, every = args.attention == "stream", max(1, args.epochs // 10)
            print(f"[2/3] training {arch}: {args.epochs} epochs, small transformer {tasks.CPU_SIZE}"
                  + (", stream attention" if stream else "") + "; the first epoch compiles first", flush=True)
            summary = api.train_policy(
                "lift", ds, root / f"{arch}{tag}", arch, "cpu", backend=args.backend, resume=not args.fresh,
                progress=lambda r: _print_row(r) if r["epoch"] % every == 0 else None,
                policy={"attention": args.attention}, seed=args.seed,
                epochs=args.epochs, eval_every=args.epochs, eval_envs=0, lr_max=args.lr, lr_min=args.lr / 10,
                period_epochs=args.epochs, batch=(8 if stream else 128) if args.batch is None else args.batch,
                passes=(10.0 if stream else 1.0) if args.passes is None else args.passes)
            ckpt = trained[arch] = summary["checkpoint"]
        out_json = root / f"eval_{arch}{tag}.json"
        print(f"[3/3] evaluating {arch}: {args.seeds} seeds x {args.envs} environments; compiling, then running",
              flush=True)
        rows.append(_evaluate(args, ckpt, arch, out_json))
        written += [ckpt, out_json]
    if len(rows) > 1:
        print()
        print(evaluate.format_table(rows))
    print(f"total {time.perf_counter() - t_start:.0f} s on {_where()}, physics in {_backend_name(args.backend)}")
    print("wrote: " + ", ".join(str(p) for p in [*datasets.values(), *written]))
    return 0


def cmd_sweep(args) -> int:
    wio.check_output_dir(args.out, "--out")
    cfg = _sweep_config(args)
    print(f"sweeping {len(cfg.points)} grid points x {cfg.seeds} seeds x {cfg.envs} environments over "
          f"{len(args.checkpoints)} checkpoint(s), physics in {_backend_name(args.backend)}, {_where()}", flush=True)
    printer = EvalProgress()

    def group_done(r):
        printer.close()
        print(f"  {r['arch']}: {r['points']} points, {r['rollouts']} rollouts, compile {r['compile_seconds']} s, "
              f"run {r['seconds']} s", flush=True)

    result = sweep_lib.sweep_checkpoints(args.checkpoints, cfg, backend=args.backend, progress=group_done,
                                         step_progress=printer)
    paths = sweep_lib.save(args.out, result, _provenance(args))
    print(sweep_lib.to_csv(result["rows"]), end="")
    if args.plot:
        paths["plot"] = sweep_lib.plot(result["rows"], result["axes"], Path(args.out) / "sweep.png", args.title)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def cmd_scan(args) -> int:
    """Train several members at once (one vmapped program), evaluate each, write the table."""
    tcfg, pcfg = _train_configs(args)
    wio.check_output_dir(args.out, "--out")
    members = scan_lib.grid_members(tcfg, [scan_lib.parse_hyper(h) for h in args.hyper or []], args.lr_min_ratio)
    if args.envs:
        eval_cfg = _sweep_config(args)
    elif args.axis:
        raise ValueError("--axis needs rollouts: --envs >= 1")
    else:
        eval_cfg, tcfg = None, config_lib.replace(tcfg, eval_envs=0)
    print(f"scanning {len(members)} {tcfg.arch} member(s) on {tcfg.task} from {tcfg.data.dataset} -> {tcfg.out}: "
          f"{tcfg.schedule.epochs} epochs on {_where()}, rollouts in {_backend_name(args.backend)}", flush=True)
    if eval_cfg is not None:
        print(f"then {len(members) * len(eval_cfg.points) * eval_cfg.rollouts} rollouts: {len(eval_cfg.points)} "
              f"grid point(s) x {eval_cfg.seeds} seeds x {eval_cfg.envs} environments per member", flush=True)
    t_start = time.perf_counter()
    result = scan_lib.scan(tcfg, pcfg, members, eval_cfg=eval_cfg, backend=args.backend,
                           progress=lambda row: _print_row(row, tcfg.schedule.epochs))
    rows = result["members"]
    report = {**_provenance(args), **config_lib.run_config(tcfg, result["policy_config"]),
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

def _count(name, low=1):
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


def _finish(p, func, physics_for: str | None = None) -> None:
    """Every verb's last options: --backend, --physics (``physics_for``: what for), --no-cache; ``func`` runs it."""
    p.add_argument("--backend", default="auto", choices=physics.CHOICES,
                   help="where the physics runs: mjx (pure JAX, any device), c (mujoco C on the CPU's cores), or "
                        "auto: c where JAX's default device is a CPU, mjx on a GPU")
    if physics_for:
        p.add_argument("--physics", nargs="+", default=None, metavar="KEY=VALUE",
                       help=f"constraint-solver overrides of the scene ({', '.join(tasks.PHYSICS_OPTIONS)}) "
                            f"{physics_for}, e.g. iterations=4 ls_iterations=4 (docs/performance.md measures their "
                            "accuracy)")
    p.add_argument("--no-cache", action="store_true",
                   help=f"do not use JAX's persistent compilation cache (${env.CACHE_ENV}, default "
                        "~/.cache/wavejax/jax), which lets a second run skip compiling")
    p.set_defaults(func=func)


def _add_rollouts(p, seeds: int | None, envs: int = 0, least_envs: int = 1, horizon: str | None = None,
                  chunk: str = "rollouts") -> None:
    """Rollouts' options: --seeds x --envs of them (where ``seeds``), --chunk (``chunk``) at once, and --horizon
    steps per ``horizon``."""
    if seeds:
        p.add_argument("--seeds", type=_count("--seeds"), default=seeds,
                       help="evaluation seeds, each a set of fixed environments")
        p.add_argument("--envs", type=_count("--envs", least_envs), default=envs,
                       help="environments per seed" + (" (0: no rollouts)" if least_envs == 0 else ""))
    p.add_argument("--chunk", type=_count("--chunk"), default=None,
                   help=f"{chunk} run at once (None: the backend's default)")
    if horizon:
        p.add_argument("--horizon", type=_count("--horizon"), default=None,
                       help=f"policy steps per {horizon} (None: the task's)")


def _add_train_args(p, out_default: str, set_note: str = "") -> None:
    p.add_argument("--task", default="lift", choices=sorted(tasks.REGISTRY), help="the task")
    p.add_argument("--arch", default="WA", choices=sorted(architectures.ARCHITECTURES), help="the architecture")
    p.add_argument("--dataset", default="data/lift", help="dataset folder written by `wavejax collect`")
    p.add_argument("--out", default=out_default, help="run folder for checkpoints")
    p.add_argument("--size", default="cpu", choices=tasks.SIZES,
                   help="model size: cpu (trains on a laptop in minutes) or paper (the task's size in the paper)")
    p.add_argument("--policy", action="append", metavar="FIELD=VALUE",
                   help="override a PolicyConfig field (layers, heads, embed, hidden, context, attention, ...)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a TrainConfig field by its name or path (epochs, batch, lr_max, weight_decay, "
                        f"eval_envs, optim.clip_norm, ...){set_note}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wavejax", description="Wave-variable imitation learning for the "
                                     "Franka Panda: collect, train, evaluate, sweep and scan.")
    parser.add_argument("--version", action="version", version=f"wavejax {wavejax.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="VERB")
    verb = lambda name, **kw: sub.add_parser(name, formatter_class=argparse.ArgumentDefaultsHelpFormatter, **kw)

    p = verb("quickstart", help="collect, train and evaluate on Lift, small enough for a CPU")
    p.add_argument("--out", default="runs/quickstart", help="folder for the dataset, checkpoints and results")
    p.add_argument("--arch", nargs="+", default=["MA"], choices=sorted(architectures.ARCHITECTURES),
                   help="architectures to train and evaluate, in turn")
    p.add_argument("--demos", type=_count("--demos"), default=200, help="teleoperated demonstrations to keep")
    p.add_argument("--demos-batch", type=_count("--demos-batch"), default=64,
                   help="episodes collected per compiled call")
    p.add_argument("--epochs", type=_count("--epochs"), default=10, help="training epochs")
    p.add_argument("--attention", default="window", choices=("window", "stream"),
                   help="the policy's attention: the paper's window, or the cached stream variant")
    p.add_argument("--batch", type=_count("--batch"), default=None,
                   help="training examples per step (None: 128 windows; 8 demonstrations with --attention stream)")
    p.add_argument("--passes", type=float, default=None,
                   help="passes over the training examples per epoch (None: 1; 10 with --attention stream)")
    p.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (cosine to a tenth of it)")
    _add_rollouts(p, 10, 50)
    p.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and of training")
    p.add_argument("--fresh", action="store_true",
                   help="start again: collect, train and evaluate anew instead of reusing what --out holds")
    _finish(p, cmd_quickstart, "for collection, training and evaluation")

    p = verb("collect", help="collect wave-teleoperated demonstrations with a scripted operator")
    p.add_argument("task", choices=sorted(tasks.REGISTRY), help="the task")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--demos", type=_count("--demos"), default=200, help="successful demonstrations to keep")
    p.add_argument("--force", action="store_true", help="replace a dataset that --out already holds")
    p.add_argument("--seed", type=int, default=0, help="episode i runs from fold_in(key(seed), i)")
    p.add_argument("--batch", type=_count("--batch"), default=64, help="episodes simulated per compiled call")
    _add_rollouts(p, None, horizon="episode", chunk="episodes inside a batch")
    p.add_argument("--arch", default="WA", choices=sorted(a for a, x in architectures.ARCHITECTURES.items()
                                                   if x.controller in architectures.WAVE_CONTROLLERS),
                   help="whose slave controller the robot runs while teleoperated: WA (impedance; its "
                        "demonstrations serve MA, WA and WA_INT), WA_OSC or WA_FORCE")
    _finish(p, cmd_collect, "to collect with (recorded in the manifest; training takes it up)")

    p = verb("replay", help="replay a dataset's demonstrations open loop and report how they end")
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--demos", type=_count("--demos"), default=None, help="how many to replay (None: all)")
    _finish(p, cmd_replay)

    p = verb("train", help="behaviour cloning from a dataset")
    _add_train_args(p, "runs/lift")
    p.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint instead of resuming")
    _finish(p, cmd_train, "for the training rollouts (None: the dataset's; sets TrainConfig.evaluation.physics)")

    p = verb("evaluate", help="the paper's protocol: seeds x fixed environments")
    p.add_argument("checkpoint", help="a checkpoint file written by `wavejax train`")
    _add_rollouts(p, 10, 50)
    p.add_argument("--json", default=None, help="also write the result to this file")
    _finish(p, cmd_evaluate, "to evaluate with (None: the checkpoint's TrainConfig.evaluation.physics)")

    p = verb("sweep", help="evaluate checkpoints over a grid of gains, ranges, latency, interpolation")
    p.add_argument("checkpoints", nargs="+", help="checkpoint files (those of one arch and size are stacked)")
    p.add_argument("--axis", action="append", metavar="NAME=V1,V2",
                   help="a grid axis: gains.<field>|gains.b|gains.k, ranges.<field>, latency, interpolate; "
                        "vector values as a:b")
    p.add_argument("--out", required=True, help="folder for sweep.csv, sweep.json (and sweep.png)")
    _add_rollouts(p, 10, 50, horizon="episode")
    p.add_argument("--plot", action="store_true", help="also plot (needs matplotlib: the plot extra)")
    p.add_argument("--title", default=None, help="plot title")
    _finish(p, cmd_sweep)

    p = verb("scan", help="train several members at once over seeds, learning rates, weight decay and dropout; "
                          "evaluate and tabulate them",
             description="Train the members of a hyperparameter scan as one vmapped program, evaluate each member's "
                         "rollout success with one sweep over the stacked members, and write OUT/scan.json, "
                         "OUT/scan.csv and OUT/member_<i>/last.ckpt.")
    _add_train_args(p, "runs/lift_scan", "; a scan runs all its epochs: no early stop")
    p.add_argument("--hyper", action="append", metavar="FIELD=V1,V2",
                   help=f"a scanned hyperparameter ({', '.join(scan_lib.SCAN_FIELDS)}); the members are the "
                        "product of all --hyper axes")
    p.add_argument("--lr-min-ratio", type=float, default=None, metavar="R",
                   help="each member's lr_min = R x its lr_max")
    p.add_argument("--axis", action="append", metavar="NAME=V1,V2",
                   help="an evaluation grid axis, as for `wavejax sweep`; success is then also reported per point")
    _add_rollouts(p, 1, 10, least_envs=0, horizon="rollout")
    _finish(p, cmd_scan, "for the rollouts (None: the dataset's; sets TrainConfig.evaluation.physics)")
    return parser


# --- the entry point ----------------------------------------------------------------------------------

def _exit_promptly_on_interrupt() -> None:
    """Make Ctrl-C end the process within about a second, even inside a long call into XLA: CPython's C-level
    handler writes the signal to a wakeup socket, and a thread watching it lets a file being written finish
    (:data:`INTERRUPT_GRACE`), removes unfinished temporary files, prints one line and exits with 130."""
    if threading.current_thread() is not threading.main_thread():
        return
    recv, send = socket.socketpair()
    _WAKEUP[:] = [recv, send]
    send.setblocking(False)
    signal.set_wakeup_fd(send.fileno(), warn_on_full_buffer=False)

    def watch():
        try:
            while signal.SIGINT not in (got := recv.recv(64)):
                if not got:  # the socket closed: the process is ending
                    return
        except OSError:
            return
        deadline = time.monotonic() + INTERRUPT_GRACE
        while wio.IN_PROGRESS and time.monotonic() < deadline:
            time.sleep(0.02)
        for tmp in list(wio.IN_PROGRESS):
            with contextlib.suppress(OSError):
                os.unlink(tmp)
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
    args.backend = physics.resolve(args.backend)  # auto: the one the verb's physics runs on, printed as such
    try:
        if getattr(args, "physics", None):  # the verbs that take --physics
            args.physics = tasks.parse_physics(args.physics)
        return args.func(args)
    except ValueError as e:  # configuration, dataset and checkpoint errors name the bad field
        print(f"wavejax: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nwavejax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
