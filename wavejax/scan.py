"""Hyperparameter scans: several models of one shape trained at once, as one vmapped program, then
evaluated with one sweep over the stacked members and tabulated.

A member is a dict over :data:`SCAN_FIELDS` (seed, learning rates, weight decay, dropout: traced values);
what changes shapes (sizes, context) is one scan per config. :func:`grid_members` makes the product of
``--hyper`` axes; :func:`scan` trains, evaluates and tabulates; :func:`to_csv` and :func:`format_table`
report.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import checkpoint, config as config_lib, optim, parallel, policy, sweep, train
from wavejax.config import TrainConfig
from wavejax.policy import PolicyConfig

SCAN_FIELDS = ("seed", *train.Hyper._fields)  # by name (``config.field_path``): the seed, then the traced ones


def scan_members(tcfg: TrainConfig, pcfg: PolicyConfig, members: list[dict]) -> list[tuple]:
    """Each member's (TrainConfig, PolicyConfig): the base configs with its overrides (a dict over
    ``SCAN_FIELDS``), and the base's train/validation split as ``data.split_seed``, which ``train`` honours."""
    out = []
    for i, m in enumerate(members):
        bad = sorted(set(m) - set(SCAN_FIELDS))
        if bad:
            raise ValueError(f"scan member {i}: fields {bad} cannot be scanned; allowed: {list(SCAN_FIELDS)} "
                             "(sizes change shapes: loop over PolicyConfigs instead)")
        out.append((config_lib.replace(tcfg, split_seed=tcfg.split, **{k: v for k, v in m.items() if k != "dropout"}),
                    dataclasses.replace(pcfg, dropout=m.get("dropout", pcfg.dropout))))
    return out


def scan(tcfg: TrainConfig, pcfg: PolicyConfig, members: list[dict], *, eval_cfg=None,
         progress: Callable[[dict], None] | None = None, backend: str = "auto") -> dict:
    """Train every member at once: one jitted epoch vmapped over the members' params, optimiser states,
    keys and :class:`wavejax.train.Hyper`.

    Member ``m`` is the computation ``train`` runs with its configs (``scan_members``), up to vmap's float
    reassociation. Runs ``schedule.epochs`` epochs (no early stop); with ``tcfg.out``, writes each member's
    checkpoint to ``out/member_<i>/last.ckpt``; then evaluates every member with one sweep over the stacked
    params on ``backend`` (``eval_cfg``, a ``sweep.SweepConfig`` checked before the training; None:
    ``evaluation.eval_envs`` environments of one seed, none if 0).

    Returns:
      ``{"members": [row, ...], "history", "seconds", ...}``: a member's row holds its hyperparameters, final
      ``loss`` and ``val_loss``, ``rollout_success`` (the mean over the grid's points and its seeds x
      environments; ``rollout_success_by_point`` too when the grid has axes), ``rollout_nan`` and
      ``checkpoint`` (None where not done); ``history`` has per-epoch ``loss``, ``lr``, ``grad_norm`` and
      ``val_loss`` lists over members.
    """
    if not members:
        raise ValueError("scan: no members")
    tcfg, task, pcfg, seq_train, seq_val, norm, manifest = train.prepare(
        config_lib.replace(tcfg, split_seed=tcfg.split), pcfg, backend)
    cfgs = scan_members(tcfg, pcfg, members)
    if eval_cfg is None and tcfg.evaluation.eval_envs:
        eval_cfg = sweep.SweepConfig(seeds=1, envs=tcfg.evaluation.eval_envs)
    if eval_cfg is not None:
        if "checkpoint" in eval_cfg.names:
            raise ValueError("--axis checkpoint: a scan's members are its checkpoint axis")
        sweep.plan(task, eval_cfg, len(cfgs))
    plan = train.epoch_plan(tcfg, pcfg, seq_train)
    steps, epochs = plan.steps, tcfg.schedule.epochs
    obs_dim = int(seq_train.obs.shape[-1])
    roots = [jax.random.key(t.seed) for t, _ in cfgs]
    params = sweep.stack_params([policy.init(pcfg, jax.random.fold_in(r, 1 << 30), obs_dim, norm) for r in roots])
    opt = jax.vmap(optim.init)(params)
    hp = train.Hyper(*(jnp.asarray(x, jnp.float32) for x in zip(*[train.hyper(t, p) for t, p in cfgs])))
    mesh = train.data_mesh(tcfg)
    params, opt, hp = parallel.replicate((params, opt, hp), mesh)
    epoch_fn = parallel.jit_on(
        jax.vmap(lambda p, o, k, h: train.epoch_step(pcfg, tcfg, seq_train, plan, p, o, k, h, mesh)), mesh)
    val_fn = (jax.jit(jax.vmap(train.make_val_fn(pcfg, seq_val, min(tcfg.schedule.batch, 256))))
              if seq_val is not None else None)
    history = []
    t_start = time.perf_counter()
    keys = lambda e: jnp.stack([jax.random.fold_in(r, e) for r in roots])  # noqa: E731
    run = lambda p, o, k: epoch_fn(p, o, k, hp)  # noqa: E731
    for params, opt, row in train.epochs(run, val_fn, params, opt, keys, 0, epochs):
        history.append(row)
        if progress:
            progress(row)
    seconds = time.perf_counter() - t_start
    params, opt = parallel.unreplicate((params, opt), mesh)
    member = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
    saved = {}  # each member's checkpoint, written before the sweep so that a failed sweep loses no training
    for i, (t, p) in enumerate(cfgs if tcfg.out else ()):
        saved[i] = str(Path(tcfg.out) / f"member_{i}" / "last.ckpt")
        own = [{k: v[i] if isinstance(v, list) else v for k, v in h.items()} for h in history]
        checkpoint.save(saved[i], config=config_lib.run_config(t, p), params=member(params, i),
                        opt_state=member(opt, i)._asdict(), dataset=manifest["sha256"],
                        metadata=train.metadata(epochs, own, steps, scan_member=i))
    swept = sweep.run(task, pcfg, [member(params, i) for i in range(len(cfgs))], eval_cfg)["rows"] if eval_cfg else []
    rows = []
    for i, (t, p) in enumerate(cfgs):
        row = {"member": i, "seed": t.seed, **train.hyper(t, p)._asdict(), "loss": history[-1]["loss"][i],
               "val_loss": history[-1]["val_loss"][i] if val_fn else None, "rollout_success": None,
               "rollout_nan": None, "checkpoint": saved.get(i)}
        points = [r for r in swept if r.get("checkpoint", 0) == i]  # its rows, in the grid's order
        if points:
            row["rollout_success"] = float(np.mean([r["mean"] for r in points]))
            row["rollout_nan"] = sum(r["nan_episodes"] for r in points)
            if eval_cfg.axes:
                row["rollout_success_by_point"] = {sweep.point_label(q): r["mean"]
                                                   for q, r in zip(eval_cfg.points, points)}
        rows.append(row)
    return {"members": rows, "history": history, "seconds": round(seconds, 2), "steps_per_epoch": steps,
            "data_devices": train.data_devices(tcfg), "params": params, "policy_config": pcfg, "task": task}


def parse_hyper(text: str):
    """``FIELD=V1,V2,...`` of a scanned hyperparameter (:data:`SCAN_FIELDS`) -> (field, values)."""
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


def grid_members(tcfg, hypers: list, lr_min_ratio: float | None = None) -> list[dict]:
    """The members of a scan: the product of the ``--hyper`` axes (the first slowest), as dicts for
    ``scan``; one member, the base config, if there are none.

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
            m["lr_min"] = lr_min_ratio * m.get("lr_max", tcfg.schedule.lr_max)
    return members


SCAN_COLUMNS = ("member", "seed", "lr_max", "lr_min", "weight_decay", "dropout", "loss", "val_loss",
                "rollout_success", "rollout_nan")


def to_csv(rows: list[dict]) -> str:
    """The scan table as CSV: ``SCAN_COLUMNS``, a ``rollout_success[<point>]`` column per evaluation grid
    point if there are several, then ``checkpoint``."""
    points = list(rows[0].get("rollout_success_by_point", {})) if rows else []
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(SCAN_COLUMNS) + [f"rollout_success[{p}]" for p in points] + ["checkpoint"])
    for r in rows:  # csv writes None (not done) as an empty cell
        by_point = [r["rollout_success_by_point"][p] for p in points]
        w.writerow([r[c] for c in SCAN_COLUMNS] + by_point + [r["checkpoint"]])
    return buf.getvalue()


def format_table(rows: list[dict]) -> str:
    cell = lambda v, fmt: format("" if v is None else v, fmt)
    lines = [f"{'member':>6} {'seed':>5} {'lr_max':>8} {'lr_min':>8} {'wd':>7} {'dropout':>7} {'loss':>9} "
             f"{'val loss':>9} {'success':>9} {'NaN':>4}"]
    for r in rows:
        lines.append(f"{r['member']:>6} {r['seed']:>5} {r['lr_max']:>8.1e} {r['lr_min']:>8.1e} "
                     f"{r['weight_decay']:>7.4f} {r['dropout']:>7.2f} {r['loss']:>9.4f} "
                     f"{cell(r['val_loss'], '>9.4f')} {cell(r['rollout_success'], '>9.3f')} "
                     f"{cell(r['rollout_nan'], '>4')}")
    return "\n".join(lines)
