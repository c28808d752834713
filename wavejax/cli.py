"""The ``wavejax`` command. This is an entry point: it sets XLA's flags before jax is imported."""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
from pathlib import Path

# MJX under vmap on CPU degrades by orders of magnitude with XLA's fusion emitters (see README).
CPU_XLA_FLAGS = "--xla_cpu_use_fusion_emitters=false"
#: number of XLA host devices on CPU; ``rollout.batched`` spreads its chunks over them (benchmarks/NOTES.md).
CPU_DEVICES_ENV = "WAVEJAX_CPU_DEVICES"


def cpu_devices() -> int:
    """XLA host devices to make on CPU: ``$WAVEJAX_CPU_DEVICES`` if set, else one per core."""
    text = os.environ.get(CPU_DEVICES_ENV)
    if text is None:
        return os.cpu_count() or 1
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{CPU_DEVICES_ENV} = {text!r} is not an integer") from None
    if value < 1:
        raise ValueError(f"{CPU_DEVICES_ENV} = {value}; must be >= 1")
    return value


def set_xla_flags(devices: int | None = None) -> None:
    """Add the CPU flags MJX needs to XLA_FLAGS; call at an entry point, before jax is imported.

    On CPU this also splits the host into ``devices`` XLA devices (default :func:`cpu_devices`: one per
    core, or ``$WAVEJAX_CPU_DEVICES``), over which ``rollout.batched`` spreads a batch: one XLA CPU device
    runs a vmapped MJX step on about one core, so this is what makes a batch use them all. A device count
    or fusion flag already in XLA_FLAGS is left alone.

    Skipped where a CUDA plugin is installed: there the flags are not needed, and the XLA of a GPU machine
    we ran on (jaxlib 0.11.2) rejects the fusion flag as unknown, fatally.
    """
    import importlib.util

    if any(importlib.util.find_spec(f"jax_cuda{v}_plugin") for v in (12, 13)):
        return
    if "jax" in sys.modules:
        if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
            # Too late to set it: a script that imported jax first runs MJX on CPU about 10x slower, with no
            # other sign (a 40-environment Lift rollout took over 12 minutes instead of under one).
            import warnings

            warnings.warn(f"jax was imported before wavejax.cli.set_xla_flags(), so XLA_FLAGS lacks "
                          f"{CPU_XLA_FLAGS} and MJX on CPU will run many times slower: call it (or import "
                          "wavejax.cli and call it) before importing jax", RuntimeWarning, stacklevel=2)
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" not in flags:
        flags = flags + " " + CPU_XLA_FLAGS
    if "xla_force_host_platform_device_count" not in flags:
        n = cpu_devices() if devices is None else devices
        if n > 1:
            flags = flags + f" --xla_force_host_platform_device_count={n}"
    os.environ["XLA_FLAGS"] = flags.strip()


def _setup_jax(cache: bool) -> None:
    set_xla_flags()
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
    if args.batch % args.chunk and args.chunk < args.batch:
        raise ValueError(f"--batch = {args.batch} must be a multiple of --chunk = {args.chunk}")
    _setup_jax(not args.no_cache)
    import jax

    from wavejax import architectures, data, evaluate, tasks

    tasks.get(args.task, "task")
    backend = evaluate.resolve_backend(args.backend)
    print(f"collecting {args.demos} {args.task} demonstrations by wave teleoperation "
          f"(slave {architectures.get(args.arch).controller}, batch {args.batch}, {jax.devices()[0].platform}, "
          f"physics in {_backend_name(backend)})")
    manifest, stats = data.collect_dataset(args.out, args.task, args.demos, arch=args.arch, seed=args.seed,
                                           batch=args.batch, chunk=args.chunk, horizon=args.horizon,
                                           progress=lambda k, a, s: _progress(k, a, s, args.demos),
                                           physics=_physics(args), backend=backend)
    print()
    if stats.kept == 0:
        print("no successful demonstration; nothing written", file=sys.stderr)
        return 1
    summary = {"demos_kept": stats.kept, "operator_success_rate": round(stats.success_rate, 4),
               "attempted": stats.attempted, "nan_episodes": stats.nan, "seconds": round(stats.seconds, 1),
               "mean_length_steps": manifest["mean_length_steps"], "out": str(args.out)}
    print(json.dumps(summary, indent=2))
    return 0 if stats.kept >= args.demos else 2


def _override(cls, base, pairs):
    """Apply ``--set field=value`` overrides to a frozen config, parsing values by the field's type."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    changes = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ValueError(f"--set {pair!r}: expected field=value")
        name, text = pair.split("=", 1)
        if name not in fields:
            raise ValueError(f"--set {name}: unknown field of {cls.__name__}; fields: {sorted(fields)}")
        current = getattr(base, name)
        try:
            if isinstance(current, bool):
                value = {"true": True, "false": False, "1": True, "0": False}[text.lower()]
            elif isinstance(current, int):
                value = int(text)
            elif isinstance(current, float):
                value = float(text)
            else:
                value = text
        except (KeyError, ValueError):
            raise ValueError(f"--set {name}={text!r}: not a valid {type(current).__name__}") from None
        changes[name] = value
    return dataclasses.replace(base, **changes)


#: model sizes: the paper's per task, and a small one that trains on a laptop CPU in minutes.
MODEL_SIZES = {
    "cpu": dict(layers=2, heads=4, embed=64, hidden=128, context=10),
    "lift": dict(layers=4, heads=8, embed=256, hidden=256, context=60),
    "door": dict(layers=6, heads=8, embed=512, hidden=512, context=60),
    "wipe": dict(layers=8, heads=12, embed=768, hidden=768, context=60),
}


def _print_row(row):
    parts = [f"epoch {row['epoch']:5d}", f"loss {row['loss']:.4f}"]
    if "val_loss" in row:
        parts.append(f"val {row['val_loss']:.4f}")
    parts += [f"lr {row['lr']:.2e}", f"{row['seconds']:.2f} s"]
    if "rollout_success" in row:
        parts.append(f"rollout success {row['rollout_success']:.2f} (NaN {row['rollout_nan']})")
    print("  ".join(parts), flush=True)


def _train_configs(args):
    """(TrainConfig, PolicyConfig) of ``train``/``scan``: the task, architecture and size checked by name."""
    from wavejax import architectures, tasks
    from wavejax.policy import PolicyConfig
    from wavejax.train import TrainConfig

    architectures.get(args.arch)
    tasks.get(args.task, "--task")
    if args.size not in MODEL_SIZES:
        raise ValueError(f"--size = {args.size!r}; allowed: {sorted(MODEL_SIZES)}")
    tcfg = TrainConfig(task=args.task, arch=args.arch, dataset=args.dataset, out=args.out)
    tcfg = _override(TrainConfig, tcfg, args.set)
    if args.physics:
        tcfg = dataclasses.replace(tcfg, physics=tasks.physics_text(_physics(args)))
    pcfg = _override(PolicyConfig, PolicyConfig(**MODEL_SIZES[args.size]), args.policy)
    return tcfg, pcfg


def cmd_train(args) -> int:
    _setup_jax(not args.no_cache)
    from wavejax import train

    tcfg, pcfg = _train_configs(args)
    import jax

    n, local = train.data_devices(tcfg), jax.local_device_count()
    print(f"training {tcfg.arch} on {tcfg.task} from {tcfg.dataset} -> {tcfg.out}; batch {tcfg.batch} split over "
          f"{n} of {local} local devices" + (" (the most that divide it; --set devices=N to choose)"
                                             if n < local and not tcfg.devices else ""))
    summary = train.train(tcfg, pcfg, resume=not args.fresh, progress=_print_row)
    print(f"done after {summary['epochs']} epochs ({summary['steps_per_epoch']} steps each); "
          f"checkpoint {summary['checkpoint']}")
    return 0


def _evaluate(ckpt, seeds, envs, chunk, out_json=None, arch=None, physics=None, backend="mjx"):
    """The protocol on a checkpoint, executed as its own architecture or as ``arch`` (one that learns the
    same thing: see :func:`wavejax.architectures.same_training`), with the checkpoint's solver overrides
    or ``physics``, its physics in ``backend`` (``evaluate.BACKENDS``, or "auto")."""
    from wavejax import evaluate, tasks, train

    tcfg, pcfg, params = train.load_policy(ckpt)
    physics = tasks.parse_physics(tcfg.physics) if physics is None else physics
    task = tasks.make(tcfg.task, arch=arch or tcfg.arch, physics=physics)
    cfg = evaluate.EvalConfig(seeds=seeds, envs=envs, chunk=chunk, backend=evaluate.resolve_backend(backend))
    result = evaluate.evaluate(task, pcfg, params, cfg)
    result["checkpoint"] = str(ckpt)
    result["physics"] = tasks.physics_text(physics)
    if out_json:
        evaluate.save_json(Path(out_json), result)
    return result


def cmd_evaluate(args) -> int:
    _setup_jax(not args.no_cache)
    from wavejax import evaluate

    result = _evaluate(args.checkpoint, args.seeds, args.envs, args.chunk, args.json, physics=_physics(args),
                       backend=args.backend)
    print(evaluate.format_table([result]))
    return 0


def cmd_quickstart(args) -> int:
    """Collect a small Lift dataset, train a small policy, evaluate it with the paper's protocol."""
    _setup_jax(not args.no_cache)
    import jax

    from wavejax import architectures, data, evaluate, train
    from wavejax.policy import PolicyConfig
    from wavejax.train import TrainConfig

    root = Path(args.out)
    physics = _physics(args)
    backend = evaluate.resolve_backend(args.backend)
    t_start = time.perf_counter()
    rows, datasets, trained = [], {}, {}
    tag = "" if args.attention == "window" else f"_{args.attention}"  # its own run folders in the same --out
    for arch in args.arch:
        # One dataset per slave controller: the impedance one serves MA, WA and WA_INT; WA_OSC gets its own.
        teleop_arch = architectures.teleop_arch(arch)
        ds = root / ("data" if teleop_arch == "WA" else f"data_{teleop_arch}")
        if teleop_arch in datasets:
            ds = datasets[teleop_arch]
        elif (ds / "manifest.json").is_file():
            have = json.loads((ds / "manifest.json").read_text()).get("physics") or {}
            if have != (physics or {}):
                raise ValueError(f"--physics = {args.physics}, but the dataset in {ds} was collected with "
                                 f"physics = {have}; choose another --out, or the same --physics")
            print(f"[1/3] reusing the dataset in {ds}")
        else:
            print(f"[1/3] collecting {args.demos} Lift demonstrations (slave "
                  f"{architectures.get(teleop_arch).controller}, physics in {_backend_name(backend)})")
            data.collect_dataset(ds, "lift", args.demos, arch=teleop_arch, seed=args.seed,
                                 batch=args.demos_batch, chunk=args.demos_batch,
                                 progress=lambda k, a, s: _progress(k, a, s, args.demos), physics=physics,
                                 backend=backend)
            print()
        datasets[teleop_arch] = ds
        twin = next((a for a in trained if architectures.same_training(a, arch)), None)
        if twin is not None:  # WA_INT learns exactly what WA does: evaluate that training as this arch
            print(f"[2/3] {arch} learns what {twin} learned (same demonstrations, observation and label); "
                  f"evaluating {twin}'s checkpoint executed as {arch}")
            ckpt = trained[twin]
        else:
            stream = args.attention == "stream"
            tcfg = TrainConfig(task="lift", arch=arch, dataset=str(ds), out=str(root / f"{arch}{tag}"),
                               epochs=args.epochs, eval_every=args.epochs, eval_envs=0, lr_max=args.lr,
                               lr_min=args.lr / 10, period_epochs=max(args.epochs, 1),
                               batch=(8 if stream else 128) if args.batch is None else args.batch,
                               passes=(10.0 if stream else 1.0) if args.passes is None else args.passes,
                               seed=args.seed)
            pcfg = PolicyConfig(**MODEL_SIZES["cpu"], attention=args.attention)
            print(f"[2/3] training {arch}: {args.epochs} epochs, small transformer {MODEL_SIZES['cpu']}"
                  + (", stream attention" if stream else ""))
            summary = train.train(tcfg, pcfg, resume=True,
                                  progress=lambda r: _print_row(r) if r["epoch"] % max(1, args.epochs // 10) == 0 else None)
            ckpt = trained[arch] = summary["checkpoint"]
        print(f"[3/3] evaluating {arch}: {args.seeds} seeds x {args.envs} environments, physics in "
              f"{_backend_name(backend)}")
        result = _evaluate(ckpt, args.seeds, args.envs, args.chunk, root / f"eval_{arch}{tag}.json", arch=arch,
                           physics=physics, backend=backend)
        rows.append(result)
        print(evaluate.format_table([result]))
    print()
    print(evaluate.format_table(rows))
    print(f"total {time.perf_counter() - t_start:.0f} s on {jax.devices()[0]}")
    return 0


def _parse_axis(text: str):
    """``NAME=V1,V2,...`` -> (name, values); a vector value is ``a:b``, a flag ``true``/``false``."""
    if "=" not in text:
        raise ValueError(f"--axis {text!r}: expected NAME=V1,V2,...")
    name, values = text.split("=", 1)

    def one(v):
        if v.lower() in ("true", "false"):
            return v.lower() == "true"
        try:
            parts = [float(x) for x in v.split(":")]
        except ValueError:
            raise ValueError(f"--axis {name}: value {v!r} is not a number, a:b vector or true/false") from None
        if len(parts) > 1:
            return tuple(parts)
        return int(parts[0]) if name in ("latency", "checkpoint") and parts[0].is_integer() else parts[0]

    return name, tuple(one(v) for v in values.split(",") if v)


def cmd_sweep(args) -> int:
    _setup_jax(not args.no_cache)
    import jax

    from wavejax import sweep

    cfg = sweep.SweepConfig(axes=tuple(_parse_axis(a) for a in args.axis or []), seeds=args.seeds,
                            envs=args.envs, chunk=args.chunk, horizon=args.horizon)
    print(f"sweeping {len(cfg.points)} grid points x {cfg.seeds} seeds x {cfg.envs} environments "
          f"over {len(args.checkpoints)} checkpoint(s) on {jax.devices()[0]}")
    result = sweep.sweep_checkpoints(
        args.checkpoints, cfg,
        progress=lambda r: print(f"  {r['arch']}: {r['points']} points, {r['rollouts']} rollouts, compile "
                                 f"{r['compile_seconds']} s, run {r['seconds']} s", flush=True))
    meta = {"command": "wavejax " + " ".join(args.argv),
            "device": str(jax.devices()[0]), "created": time.strftime("%Y-%m-%dT%H:%M:%S")}
    paths = sweep.save(args.out, result, meta)
    print(sweep.to_csv(result["rows"]), end="")
    if args.plot:
        paths["plot"] = sweep.plot(result["rows"], result["axes"], Path(args.out) / "sweep.png", args.title)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def _parse_hyper(text: str):
    """``FIELD=V1,V2,...`` of a scanned hyperparameter (``train.SCAN_FIELDS``) -> (field, values)."""
    from wavejax.train import SCAN_FIELDS

    if "=" not in text:
        raise ValueError(f"--hyper {text!r}: expected FIELD=V1,V2,...")
    name, values = text.split("=", 1)
    if name not in SCAN_FIELDS:
        raise ValueError(f"--hyper {name}: cannot be scanned; allowed: {list(SCAN_FIELDS)} (sizes change "
                         "shapes: run one scan per --size or --policy)")
    kind = int if name == "seed" else float
    out = []
    for v in (v for v in values.split(",") if v):
        try:
            out.append(kind(v))
        except ValueError:
            raise ValueError(f"--hyper {name}={v!r}: not a valid {kind.__name__}") from None
    if not out:
        raise ValueError(f"--hyper {name}: no values")
    return name, tuple(out)


def scan_members(tcfg, hypers: list, lr_min_ratio: float | None = None) -> list[dict]:
    """The members of a scan: the product of the ``--hyper`` axes (the first slowest), as dicts for
    ``train.scan``; one member, the base config, if there are none.

    With ``lr_min_ratio`` each member's ``lr_min`` is that fraction of its ``lr_max`` (the base's if
    ``lr_max`` is not scanned).
    """
    names = [n for n, _ in hypers]
    if len(set(names)) != len(names):
        raise ValueError(f"--hyper fields {names} repeat a field")
    if lr_min_ratio is not None:
        if "lr_min" in names:
            raise ValueError("--lr-min-ratio and --hyper lr_min both set lr_min; give one of them")
        if not 0 < lr_min_ratio <= 1:
            raise ValueError(f"--lr-min-ratio = {lr_min_ratio}; allowed (0, 1]")
    members = [dict(zip(names, combo)) for combo in itertools.product(*(v for _, v in hypers))]
    if lr_min_ratio is not None:
        for m in members:
            m["lr_min"] = lr_min_ratio * m.get("lr_max", tcfg.lr_max)
    return members


SCAN_COLUMNS = ("member", "seed", "lr_max", "lr_min", "weight_decay", "dropout", "loss", "val_loss",
                "rollout_success", "rollout_nan")


def _point_label(point: dict) -> str:
    """A grid point as a column name: ``gains.b=50,latency=3``."""
    from wavejax.sweep import _plain

    def text(value):
        value = _plain(value)
        if isinstance(value, list):
            return ":".join(f"{x:g}" for x in value)
        return f"{value:g}" if isinstance(value, float) else str(value)

    return ",".join(f"{name}={text(value)}" for name, value in point.items())


def scan_rows(result: dict, eval_cfg=None) -> list[dict]:
    """One row per member of ``train.scan``'s result: its hyperparameters, final training and validation
    loss, rollout success (the mean over the evaluation grid and seeds x environments; per grid point too
    when the evaluation has axes), NaN episodes and checkpoint."""
    import numpy as np

    rows = []
    for i, m in enumerate(result["members"]):
        row = {"member": i, **m["hyper"], "loss": m["loss"], "val_loss": m["val_loss"]}
        if "rollout_success" in m:
            success = m["rollout_success"]
            by_point = success if isinstance(success, list) else [success]
            row["rollout_success"] = float(np.mean(by_point))
            row["rollout_nan"] = m["rollout_nan"]
            if eval_cfg is not None and eval_cfg.axes:
                row["rollout_success_by_point"] = {_point_label(q): v for q, v in zip(eval_cfg.points, by_point)}
        else:
            row["rollout_success"] = row["rollout_nan"] = None
        row["checkpoint"] = m.get("checkpoint")
        rows.append(row)
    return rows


def scan_csv(rows: list[dict]) -> str:
    """The scan table as CSV: ``SCAN_COLUMNS``, a ``rollout_success[<point>]`` column per evaluation grid
    point if there are several, then ``checkpoint``."""
    import csv
    import io

    points = list(rows[0].get("rollout_success_by_point", {})) if rows else []
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(SCAN_COLUMNS) + [f"rollout_success[{p}]" for p in points] + ["checkpoint"])
    for r in rows:
        cells = [r[c] for c in SCAN_COLUMNS] + [r["rollout_success_by_point"][p] for p in points]
        w.writerow(["" if c is None else c for c in cells + [r["checkpoint"]]])
    return buf.getvalue()


def _scan_table(rows: list[dict]) -> str:
    cell = lambda v, fmt: format("" if v is None else v, fmt)
    lines = [f"{'member':>6} {'seed':>5} {'lr_max':>8} {'lr_min':>8} {'wd':>7} {'dropout':>7} {'loss':>9} "
             f"{'val loss':>9} {'success':>9} {'NaN':>4}"]
    for r in rows:
        lines.append(f"{r['member']:>6} {r['seed']:>5} {r['lr_max']:>8.1e} {r['lr_min']:>8.1e} "
                     f"{r['weight_decay']:>7.4f} {r['dropout']:>7.2f} {r['loss']:>9.4f} "
                     f"{cell(r['val_loss'], '>9.4f')} {cell(r['rollout_success'], '>9.3f')} "
                     f"{cell(r['rollout_nan'], '>4')}")
    return "\n".join(lines)


def cmd_scan(args) -> int:
    """Train several members at once (one vmapped program), evaluate each, write the table."""
    _setup_jax(not args.no_cache)
    import jax

    from wavejax import sweep, tasks, train
    from wavejax.data import _atomic_write

    tcfg, pcfg = _train_configs(args)
    members = scan_members(tcfg, [_parse_hyper(h) for h in args.hyper or []], args.lr_min_ratio)
    train.scan_members(tcfg, pcfg, members)  # every member's configs are valid before anything runs
    eval_cfg = None
    axes = tuple(_parse_axis(a) for a in args.axis or [])
    if args.envs:
        if "checkpoint" in (name for name, _ in axes):
            raise ValueError("--axis checkpoint: a scan's members are its checkpoint axis")
        eval_cfg = sweep.SweepConfig(axes=axes, seeds=args.seeds, envs=args.envs,
                                     chunk=args.chunk or args.envs, horizon=args.horizon)
        total = len(members) * len(eval_cfg.points) * eval_cfg.seeds * eval_cfg.envs
        if total % min(eval_cfg.chunk, total):
            raise ValueError(f"--chunk = {eval_cfg.chunk} must divide members x points x seeds x envs = "
                             f"{len(members)} x {len(eval_cfg.points)} x {eval_cfg.seeds} x {eval_cfg.envs} "
                             f"= {total}")
        sweep.make_grid(train.task_for(tcfg), eval_cfg, checkpoints=len(members))
    elif axes:
        raise ValueError("--axis needs rollouts: --envs >= 1")
    else:
        tcfg = dataclasses.replace(tcfg, eval_envs=0)
    print(f"scanning {len(members)} {tcfg.arch} member(s) on {tcfg.task} from {tcfg.dataset} -> {tcfg.out}: "
          f"{tcfg.epochs} epochs on {jax.devices()[0]}", flush=True)
    t_start = time.perf_counter()
    clock = [t_start]

    def progress(row):
        now = time.perf_counter()
        parts = [f"epoch {row['epoch']:5d}/{tcfg.epochs}", "loss " + " ".join(f"{x:.4f}" for x in row["loss"])]
        if "val_loss" in row:
            parts.append("val " + " ".join(f"{x:.4f}" for x in row["val_loss"]))
        print("  ".join(parts + [f"{now - clock[0]:.2f} s"]), flush=True)
        clock[0] = now

    if eval_cfg is not None:
        print(f"then {len(members) * len(eval_cfg.points) * eval_cfg.seeds * eval_cfg.envs} rollouts: "
              f"{len(eval_cfg.points)} grid point(s) x {eval_cfg.seeds} seeds x {eval_cfg.envs} environments "
              "per member", flush=True)
    result = train.scan(tcfg, pcfg, members, eval_cfg=eval_cfg, progress=progress)
    rows = scan_rows(result, eval_cfg)
    report = {"command": "wavejax " + " ".join(args.argv), "device": str(jax.devices()[0]),
              "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "train": dataclasses.asdict(tcfg),
              "policy": dataclasses.asdict(result["policy_config"]),
              "evaluation": sweep.config_dict(eval_cfg) if eval_cfg else None, "members": rows,
              "history": result["history"], "steps_per_epoch": result["steps_per_epoch"],
              "train_seconds": result["seconds"], "total_seconds": round(time.perf_counter() - t_start, 2)}
    out = Path(args.out)
    paths = {"json": out / "scan.json", "csv": out / "scan.csv"}
    _atomic_write(paths["json"], lambda f: f.write(json.dumps(report, indent=2).encode()))
    _atomic_write(paths["csv"], lambda f: f.write(scan_csv(rows).encode()))
    print(_scan_table(rows))
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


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
                   help=f"constraint-solver overrides of the scene (wavejax.tasks.PHYSICS_OPTIONS) {what}, "
                        "e.g. iterations=4 ls_iterations=4 (benchmarks/NOTES.md §7.2 measures their accuracy)")


def _physics(args) -> dict | None:
    from wavejax import tasks

    return tasks.parse_physics(args.physics) if args.physics else None


def _add_backend(p, default: str, what: str = "the evaluation's") -> None:
    p.add_argument("--backend", default=default, choices=("auto", "mjx", "c"),  # "auto" + evaluate.BACKENDS
                   help=f"where {what} physics runs: mjx; c, mujoco C on the host's cores (every task; "
                        "several times faster on a CPU at hundreds of rollouts, slower at tens; README, "
                        "'Evaluation with the physics in mujoco C'); auto, c where JAX's default device is a "
                        "CPU and mjx elsewhere")


def _backend_name(backend: str) -> str:
    return "mujoco C" if backend == "c" else "MJX"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wavejax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("collect", help="collect wave-teleoperated demonstrations with a scripted operator")
    p.add_argument("task", help="task name (lift, door, wipe)")
    p.add_argument("--demos", type=_positive("--demos"), default=200, help="successful demos to keep")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=_positive("--batch"), default=64, help="episodes simulated at once")
    p.add_argument("--chunk", type=_positive("--chunk"), default=32, help="vmap chunk inside a batch")
    p.add_argument("--horizon", type=_positive("--horizon"), default=None, help="policy steps per episode")
    p.add_argument("--arch", default="WA", help="whose slave controller the robot runs while teleoperated: WA "
                   "(impedance; its demos serve MA, WA and WA_INT), WA_OSC or WA_FORCE")
    _add_physics(p, "to collect with (recorded in the manifest; training takes it up)")
    _add_backend(p, "mjx", "the collection's")
    p.add_argument("--no-cache", action="store_true", help="disable JAX's persistent compilation cache")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("train", help="behaviour cloning from a dataset")
    p.add_argument("--task", default="lift")
    p.add_argument("--arch", default="WA", help="MA, WA, WA_OSC, WA_INT or WA_FORCE")
    p.add_argument("--dataset", default="data/lift")
    p.add_argument("--out", default="runs/lift")
    p.add_argument("--size", default="cpu", help=f"model size preset: {sorted(MODEL_SIZES)}")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a TrainConfig field")
    p.add_argument("--policy", action="append", metavar="FIELD=VALUE", help="override a PolicyConfig field")
    p.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint instead of resuming")
    _add_physics(p, "for the training rollouts (default: the dataset's; sets TrainConfig.physics)")
    p.add_argument("--no-cache", action="store_true")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="the paper's protocol: seeds x fixed environments")
    p.add_argument("checkpoint")
    p.add_argument("--seeds", type=_positive("--seeds"), default=10)
    p.add_argument("--envs", type=_positive("--envs"), default=50)
    p.add_argument("--chunk", type=_positive("--chunk"), default=50, help="rollouts vmapped at once (MJX)")
    _add_backend(p, "mjx")
    p.add_argument("--json", default=None, help="write the result here")
    _add_physics(p, "to evaluate with (default: the checkpoint's TrainConfig.physics)")
    p.add_argument("--no-cache", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("sweep", help="evaluate checkpoints over a grid of gains, ranges, latency, interpolation")
    p.add_argument("checkpoints", nargs="+", help="checkpoint files (same arch and size are stacked)")
    p.add_argument("--axis", action="append", metavar="NAME=V1,V2",
                   help="a grid axis: gains.<field>|gains.b|gains.k, ranges.<field>, latency, interpolate; "
                        "vector values as a:b")
    p.add_argument("--seeds", type=_positive("--seeds"), default=10)
    p.add_argument("--envs", type=_positive("--envs"), default=50)
    p.add_argument("--chunk", type=_positive("--chunk"), default=50)
    p.add_argument("--horizon", type=_positive("--horizon"), default=None)
    p.add_argument("--out", required=True, help="folder for sweep.csv, sweep.json (and sweep.png)")
    p.add_argument("--plot", action="store_true", help="also plot (needs matplotlib)")
    p.add_argument("--title", default=None, help="plot title")
    p.add_argument("--no-cache", action="store_true")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("scan", help="train several members at once over seeds, learning rates, weight decay, "
                                    "dropout; evaluate and tabulate them",
                       description="Train the members of a hyperparameter scan as one vmapped program "
                                   "(wavejax.train.scan), evaluate each member's rollout success with one "
                                   "sweep over the stacked members, and write OUT/scan.json, OUT/scan.csv and "
                                   "OUT/member_<i>/last.ckpt.")
    p.add_argument("--task", default="lift")
    p.add_argument("--arch", default="WA", help="MA, WA, WA_OSC, WA_INT or WA_FORCE")
    p.add_argument("--dataset", default="data/lift")
    p.add_argument("--out", default="runs/lift_scan", help="folder for scan.json, scan.csv, member_<i>/")
    p.add_argument("--size", default="cpu", help=f"model size preset: {sorted(MODEL_SIZES)}")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a field of the base TrainConfig (a scan runs all its epochs: no early stop)")
    p.add_argument("--policy", action="append", metavar="FIELD=VALUE", help="override a PolicyConfig field")
    p.add_argument("--hyper", action="append", metavar="FIELD=V1,V2",
                   help="a scanned hyperparameter: seed, lr_max, lr_min, weight_decay or dropout; the members "
                        "are the product of all --hyper axes")
    p.add_argument("--lr-min-ratio", type=float, default=None, metavar="R",
                   help="each member's lr_min = R x its lr_max")
    p.add_argument("--axis", action="append", metavar="NAME=V1,V2",
                   help="an evaluation grid axis, as for `wavejax sweep` (gains.<field>, ranges.<field>, latency, "
                        "interpolate); success is then also reported per grid point")
    p.add_argument("--seeds", type=_positive("--seeds"), default=1, help="evaluation seeds")
    p.add_argument("--envs", type=_nonnegative("--envs"), default=10,
                   help="evaluation environments per seed (0: no rollouts)")
    p.add_argument("--chunk", type=_positive("--chunk"), default=None, help="rollouts vmapped at once (--envs)")
    p.add_argument("--horizon", type=_positive("--horizon"), default=None, help="rollout policy steps")
    _add_physics(p, "for the rollouts (default: the dataset's; sets TrainConfig.physics)")
    p.add_argument("--no-cache", action="store_true")
    p.set_defaults(func=cmd_scan)

    p = sub.add_parser("quickstart", help="collect, train and evaluate on Lift, small enough for a CPU",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", default="runs/quickstart", help="folder for the dataset, checkpoints and results")
    p.add_argument("--arch", nargs="+", default=["MA"], help="architectures to train and evaluate, in turn")
    p.add_argument("--demos", type=_positive("--demos"), default=200, help="teleoperated demonstrations to keep")
    p.add_argument("--demos-batch", type=_positive("--demos-batch"), default=64,
                   help="episodes collected per compiled call")
    p.add_argument("--epochs", type=_positive("--epochs"), default=10, help="training epochs")
    p.add_argument("--attention", default="window", choices=("window", "stream"),
                   help="the policy's attention: the paper's window, or the cached stream variant (README)")
    p.add_argument("--batch", type=_positive("--batch"), default=None,
                   help="training examples per step (default: 128 windows; 8 demonstrations with --attention stream)")
    p.add_argument("--passes", type=float, default=None,
                   help="passes over the training examples per epoch (default: 1; 10 with --attention stream, "
                        "for about as many steps)")
    p.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (cosine to a tenth of it)")
    p.add_argument("--seeds", type=_positive("--seeds"), default=10, help="evaluation seeds")
    p.add_argument("--envs", type=_positive("--envs"), default=50, help="fixed environments per seed")
    p.add_argument("--chunk", type=_positive("--chunk"), default=50,
                   help="evaluation rollouts vmapped at once (MJX)")
    _add_backend(p, "auto", "the collection's and the evaluation's")
    p.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and of training")
    _add_physics(p, "for collection, training and evaluation")
    p.add_argument("--no-cache", action="store_true", help="disable JAX's persistent compilation cache")
    p.set_defaults(func=cmd_quickstart)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        return args.func(args)
    except ValueError as e:  # configuration, dataset and checkpoint errors name the bad field
        print(f"wavejax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
