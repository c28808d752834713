"""Evaluation sweeps: a grid of settings evaluated under the seeds x environments protocol in one jitted call.

A sweep is a list of axes, each a name and its values; the grid is their Cartesian product. Axis names:

* ``gains.<field>``: a :class:`~wavejax.controllers.ControllerConfig` field (``b_v``, ``k_w``, ``damping``,
  ``d_over_b``, ``osc_kp``, ...), or ``gains.b`` / ``gains.k`` for the linear and angular parts at once. Each
  point's config is validated and made ``Gains``, so the companion damping ``d = d_over_b * b`` follows ``b``.
* ``ranges.<field>``: a field of the task's randomisation ``Ranges`` (Lift: ``cube_half``, ``cube_xy``,
  ``cube_yaw``, ``joint_noise``), broadcast to its shape: a scalar cube half-size fixes the size, a pair is a range.
* ``latency``: policy latency [control ticks], ``0 <= latency < 25`` (see ``tasks.base.hold_or_ramp``).
* ``interpolate``: hold (False) or ramp (True) the 20 Hz command over the 25 ticks.
* ``checkpoint``: which of the given policies (same architecture and network shape: their params are stacked).

Every point's settings are traced, gathered per rollout in one jitted ``vmap``; only what changes shapes or
the graph (task, architecture, wave loop, network size, horizon, chunk) is static, looped over outside jit
(:func:`sweep_checkpoints`). All points see the same environments (``evaluate.env_keys``), so differences
between points are not environment sampling noise.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import config as config_lib, controllers, evaluate, io as wio, rollout, tasks as tasks_lib
from wavejax.tasks.base import TICKS, TaskParams

GAIN_ALIASES = {"b": ("b_v", "b_w"), "k": ("k_v", "k_w")}
SPECIAL_AXES = ("latency", "interpolate", "checkpoint")


@dataclasses.dataclass(frozen=True)
class SweepConfig(evaluate.EvalConfig):
    """The evaluation protocol (:class:`~wavejax.evaluate.EvalConfig`) at every point of the grid of ``axes``,
    ``((name, (value, ...)), ...)``: their product, the first axis slowest. ``chunk`` must divide points x seeds
    x envs."""

    axes: tuple = ()

    def __post_init__(self):
        super().__post_init__()
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"SweepConfig.axes names {list(self.names)} repeat an axis")
        for name, values in self.axes:
            if len(values) < 1:
                raise ValueError(f"SweepConfig.axes {name!r} has no values")

    @property
    def names(self) -> tuple:
        return tuple(a[0] for a in self.axes)

    @property
    def points(self) -> list[dict]:
        """Grid points as ``{axis name: value}``, in row order."""
        return [dict(zip(self.names, combo)) for combo in itertools.product(*(a[1] for a in self.axes))]


class Grid(NamedTuple):
    """Every grid point's traced settings, stacked on a leading (G,) axis."""

    gains: controllers.Gains
    ranges: Any
    latency: jax.Array       # (G,) float32 [ticks]
    interpolate: jax.Array   # (G,) bool
    checkpoint: jax.Array    # (G,) int32 index into the stacked policy params


def parse_axis(text: str):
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


def make_grid(task, cfg: SweepConfig, checkpoints: int = 1) -> Grid:
    """The traced settings of every grid point of ``cfg`` for ``task``, over a base of the published gains, the
    task's default ranges and its architecture's hold or ramp (an axis of one value sets another base);
    ``checkpoints``: how many policies a ``checkpoint`` axis may index."""
    base_cc = controllers.ControllerConfig(loop=task.loop)
    base_ranges = task.spec.default_ranges()
    gains = sorted(GAIN_ALIASES) + [f.name for f in dataclasses.fields(base_cc) if f.name != "loop"]
    for name in cfg.names:
        group, _, field = name.partition(".")
        if not (name in SPECIAL_AXES or group == "gains" and field in gains
                or group == "ranges" and field in base_ranges._fields):
            raise ValueError(f"sweep axis {name!r} is unknown; allowed: {list(SPECIAL_AXES)}, "
                             f"gains.<{'|'.join(gains)}>, ranges.<{'|'.join(base_ranges._fields)}>")

    def settings(point: dict) -> Grid:
        cc_changes, r_changes, special = {}, {}, {"latency": 0, "interpolate": task.arch.interpolate, "checkpoint": 0}
        for name, value in point.items():
            group, _, field = name.partition(".")
            if group == "gains":
                cc_changes.update(dict.fromkeys(GAIN_ALIASES.get(field, (field,)), float(value)))
            elif group == "ranges":
                default = getattr(base_ranges, field)
                try:
                    r_changes[field] = jnp.broadcast_to(jnp.asarray(value, default.dtype), default.shape)
                except ValueError:
                    raise ValueError(f"sweep axis {name!r}: value {value!r} does not broadcast to the "
                                     f"field's shape {tuple(default.shape)}") from None
            elif name == "interpolate":
                if value not in (True, False, 0, 1):
                    raise ValueError(f"sweep axis 'interpolate': value {value!r}; allowed True/False")
                special[name] = bool(value)
            else:  # latency [ticks] or checkpoint: an integer below its limit
                limit = TICKS if name == "latency" else checkpoints
                if int(value) != value or not 0 <= value < limit:
                    raise ValueError(f"sweep axis {name!r}: value {value!r}; allowed integers 0..{limit - 1}")
                special[name] = int(value)
        return Grid(gains=dataclasses.replace(base_cc, **cc_changes).gains(), ranges=base_ranges._replace(**r_changes),
                    latency=jnp.float32(special["latency"]), interpolate=jnp.bool_(special["interpolate"]),
                    checkpoint=jnp.int32(special["checkpoint"]))

    return jax.tree.map(lambda *xs: jnp.stack(xs), *[settings(p) for p in cfg.points])


def make_sweep_fn(task, policy_config, chunk: int, horizon: int | None = None, stacked: bool = False,
                  record=None, progress=None):
    """Jitted ``(grid, point index (B,), keys (B,), policy params) -> ((success, nan, policy steps taken),
    record(final state) or None)`` over (B,). With ``stacked`` the policy params carry a leading checkpoint
    axis, indexed by ``grid.checkpoint``, else every rollout shares them. ``record``: optional
    ``TaskState -> pytree``; ``progress``: see ``rollout.run_until_done_batch``."""
    measure = lambda ts: ((ts.success, ts.nan, ts.t), record(ts) if record else None)

    def fn(grid: Grid, idx, keys, pparams):
        def setup(g):
            pick = lambda tree: jax.tree.map(lambda a: a[g], tree)
            params = TaskParams(gains=pick(grid.gains), ranges=pick(grid.ranges))
            pp = jax.tree.map(lambda a: a[grid.checkpoint[g]], pparams) if stacked else pparams
            actor = rollout.policy_actor(task, params, policy_config, interpolate=grid.interpolate[g],
                                         latency=grid.latency[g])
            return params, actor, pp

        def run(x, sims):
            return jax.vmap(measure)(rollout.run_until_done_batch(task, setup, x[1], x[0], horizon, sims, progress))

        return rollout.batched(run, (idx, keys), chunk, per_chunk=True, backend=task.backend)

    return jax.jit(fn)


def stack_params(params_list: list):
    """Stack policies of one network shape on a leading axis (a clear error if their shapes differ)."""
    shapes = [jax.tree.map(jnp.shape, p) for p in params_list]
    for i, s in enumerate(shapes[1:], 1):
        if s != shapes[0]:
            raise ValueError(f"checkpoint {i} has other parameter shapes than checkpoint 0; "
                             "different sizes are looped, not stacked")
    return jax.tree.map(lambda *xs: jnp.stack(xs), *params_list)


def plan(task, cfg: SweepConfig, checkpoints: int = 1) -> tuple:
    """What :func:`run` runs for ``checkpoints`` policies on ``task``: (``cfg``, with a ``checkpoint`` axis
    over them if there are several and it has none; its :class:`Grid`; its chunk). A ValueError, before
    anything runs, for an axis, a value or a chunk that cannot run."""
    if checkpoints > 1 and "checkpoint" not in cfg.names:
        cfg = dataclasses.replace(cfg, axes=(("checkpoint", tuple(range(checkpoints))),) + tuple(cfg.axes))
    grid = make_grid(task, cfg, checkpoints)
    total = len(cfg.points) * cfg.rollouts
    chunk = rollout.default_chunk(task.backend, total, cfg.chunk)
    if total % chunk:
        axes = " x ".join(f"{len(values)} {name}" for name, values in cfg.axes) or "no axis"
        raise ValueError(f"points ({axes}) x seeds x envs = {len(cfg.points)} x {cfg.seeds} x {cfg.envs} = {total} "
                         f"is not a multiple of chunk = {chunk}")
    return cfg, grid, chunk


def run(task, policy_config, pparams_list: list, cfg: SweepConfig, labels: list | None = None,
        record=None, sweep_fn=None, progress=None) -> dict:
    """Evaluate every grid point of ``cfg`` for policies of one architecture and shape.

    Args:
      pparams_list: the policies' params (sharing ``policy_config``); several need a ``checkpoint`` axis (added
        if missing: :func:`plan`), on which ``labels`` name them (``0, 1, ...`` if None).
      record: optional ``TaskState -> pytree`` kept per rollout as ``result["recorded"]`` (G, N, ...).
      sweep_fn: a :func:`make_sweep_fn` to reuse (same chunk, horizon, stacking and record): sweeps of
        the same grid size then skip tracing and compiling again.
      progress: hears of the phases, as ``evaluate.evaluate``'s does.

    Returns:
      ``{"rows", "axes", "compile_seconds", "seconds", "per_env_success" (G, N), ...}``; a row per grid point:
      task, arch, the axis values, ``evaluate.summarize``'s summary of it (less ``per_env_success``),
      ``rollouts`` and ``mean_steps``.
    """
    n_ckpt = len(pparams_list)
    if n_ckpt < 1:
        raise ValueError("run: no policy given")
    cfg, grid, chunk = plan(task, cfg, n_ckpt)
    G, N = len(cfg.points), cfg.rollouts
    stacked = n_ckpt > 1
    pparams = stack_params(pparams_list) if stacked else pparams_list[0]
    step = (lambda t, done, n: progress("step", int(t), int(done), int(n))) if progress else None
    fn = sweep_fn or make_sweep_fn(task, policy_config, chunk, cfg.horizon, stacked, record, step)
    idx = jnp.repeat(jnp.arange(G, dtype=jnp.int32), N)
    keys = jnp.tile(evaluate.env_keys(cfg.seeds, cfg.envs), G)
    t0 = time.perf_counter()
    compiled = fn.lower(grid, idx, keys, pparams).compile()
    t1 = time.perf_counter()
    if progress:
        progress("compiled", t1 - t0, G * N, cfg.horizon or task.horizon)
    (success, nan, steps), recorded = jax.block_until_ready(compiled(grid, idx, keys, pparams))
    t2 = time.perf_counter()
    success, nan, steps = (np.asarray(x).reshape(G, N) for x in (success, nan, steps))
    labels = labels or list(range(n_ckpt))
    rows = []
    for g, point in enumerate(cfg.points):
        s = evaluate.summarize(success[g], nan[g], cfg.seeds, cfg.envs)
        del s["per_env_success"]
        rows.append({"task": task.name, "arch": task.arch.name,
                     **{k: labels[v] if k == "checkpoint" else plain(v) for k, v in point.items()},
                     **s, "rollouts": N, "mean_steps": float(steps[g].mean())})
    out = {"rows": rows, "axes": list(cfg.names), "seeds": cfg.seeds, "envs": cfg.envs,
           "horizon": cfg.horizon or task.horizon, "chunk": chunk, "points": G, "rollouts": G * N,
           "compile_seconds": round(t1 - t0, 2), "seconds": round(t2 - t1, 2),
           "per_env_success": success.astype(int).tolist()}
    if record:
        out["recorded"] = jax.tree.map(lambda x: np.asarray(x).reshape((G, N) + x.shape[1:]), recorded)
    return out


def plain(value):
    """A JSON/CSV-friendly version of an axis value."""
    if isinstance(value, (list, tuple, np.ndarray)):
        return [float(v) for v in np.ravel(value)]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    return float(value)


def sweep_checkpoints(paths: list, cfg: SweepConfig, progress=None, backend: str = "auto",
                      step_progress=None) -> dict:
    """Sweep checkpoint files on ``backend``: those of one task, architecture, physics and network shape are
    stacked on the ``checkpoint`` axis, each other group swept in turn (a new compile, reusing JAX's cache).
    ``progress(run summary)`` hears of each group done, ``step_progress`` (:func:`run`'s ``progress``) of its phases."""
    groups: dict = {}
    for path in paths:
        tcfg, pcfg, params = config_lib.load_policy(path)
        # Dropout does not act in rollouts: members of a scan with different rates stack together.
        groups.setdefault((tcfg.task, tcfg.arch, tcfg.evaluation.physics, dataclasses.replace(pcfg, dropout=0.0)),
                          []).append((str(path), params))
    rows, runs = [], []
    for (task_name, arch, physics, pcfg), members in groups.items():
        task = tasks_lib.make(task_name, arch=arch, physics=tasks_lib.parse_physics(physics), backend=backend)
        res = run(task, pcfg, [p for _, p in members], cfg, labels=[n for n, _ in members], progress=step_progress)
        for r in res["rows"]:
            r.setdefault("checkpoint", members[0][0])
        rows += res["rows"]
        runs.append({k: v for k, v in res.items() if k != "rows"}
                    | {"task": task_name, "arch": arch, "physics": physics, "checkpoints": [n for n, _ in members]})
        if progress:
            progress(runs[-1])
    axes = ["checkpoint"] + [a for a in cfg.names if a != "checkpoint"]
    return {"rows": rows, "axes": axes, "runs": runs, "config": config_dict(cfg)}


def config_dict(cfg: SweepConfig) -> dict:
    d = dataclasses.asdict(cfg)
    d["axes"] = [[name, [plain(v) for v in values]] for name, values in cfg.axes]
    return d


# --- output ----------------------------------------------------------------------------------------

TABLE_COLUMNS = ("mean", "sd", "nan_episodes", "successes", "failures", "rollouts", "mean_steps")


def to_csv(rows: list[dict]) -> str:
    """One row per grid point: task, arch, the axis values, the summary, then ``seed_<i>`` success rates."""
    if not rows:
        return ""
    axis_cols = [k for k in rows[0] if k not in TABLE_COLUMNS and k != "per_seed"]
    n_seeds = len(rows[0]["per_seed"])
    header = axis_cols + list(TABLE_COLUMNS) + [f"seed_{i}" for i in range(n_seeds)]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([axis_text(r[c]) for c in axis_cols] + [r[c] for c in TABLE_COLUMNS] + list(r["per_seed"]))
    return buf.getvalue()


def axis_text(value) -> str:
    """An axis value as a table cell or label: ``50``, ``0.021``, ``True``, a label as it is, a vector as ``a:b``."""
    if isinstance(value, str):
        return value
    value = plain(value)
    return ":".join(map(axis_text, value)) if isinstance(value, list) else str(value).removesuffix(".0")


def point_label(point: dict, sep: str = ",") -> str:
    """A grid point as a name (a column's, a legend's): ``gains.b=50,latency=3``."""
    return sep.join(f"{name}={axis_text(value)}" for name, value in point.items())


def save(out_dir, result: dict, meta: dict | None = None) -> dict:
    """Write ``sweep.csv`` and ``sweep.json`` (result plus ``meta``) into ``out_dir``; returns the paths."""
    out = Path(out_dir)  # (the writes make it)
    paths = {"csv": out / "sweep.csv", "json": out / "sweep.json"}
    wio.write_text(paths["csv"], to_csv(result["rows"]))
    wio.write_json(paths["json"], {k: v for k, v in result.items() if k != "recorded"} | {"meta": meta or {}})
    return paths


def plot(rows: list[dict], axes: list[str], path, title: str | None = None):
    """Success against the swept axes, with error bars of one sd over seeds: a line for one varying axis, a
    heatmap of the mean with cells labelled mean ± sd for two, else lines over the first, one per combination
    of the others. Needs matplotlib (the ``plot`` extra)."""
    try:
        # A bare Figure, not pyplot: no display, and the caller's backend (a notebook's inline one) is kept.
        from matplotlib.figure import Figure
    except ImportError:
        raise ImportError("sweep plots need matplotlib: pip install 'wavejax[plot]'") from None
    key = lambda v: tuple(v) if isinstance(v, list) else v
    varying = [a for a in axes if len({key(r[a]) for r in rows}) > 1] or axes[-1:]
    fig = Figure(figsize=(6, 4.5))
    ax = fig.subplots()
    if len(varying) == 2:
        ya, xa = varying
        cells = {(key(r[ya]), key(r[xa])): r for r in rows}
        ys, xs = (list(dict.fromkeys(c[i] for c in cells)) for i in (0, 1))
        mean, sd = (np.array([[cells[y, x][stat] if (y, x) in cells else np.nan for x in xs] for y in ys])
                    for stat in ("mean", "sd"))
        im = ax.imshow(mean, origin="lower", vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        for (i, j), m in np.ndenumerate(mean):
            ax.text(j, i, f"{m:.2f}\n± {sd[i, j]:.2f}", ha="center", va="center", fontsize=8,
                    color="white" if m < 0.6 else "black")
        ax.set_xticks(range(len(xs)), [axis_text(x) for x in xs])
        ax.set_yticks(range(len(ys)), [axis_text(y) for y in ys])
        ax.set(xlabel=xa, ylabel=ya)
        fig.colorbar(im, ax=ax, label="success rate (mean over seeds)")
    else:
        xa, rest = varying[0], varying[1:]
        series: dict = {}
        for r in rows:
            series.setdefault(tuple(key(r[a]) for a in rest), []).append(r)
        for name, rs in series.items():
            xs = [axis_text(r[xa]) if isinstance(r[xa], (list, str, bool)) else r[xa] for r in rs]
            ax.errorbar(xs, [r["mean"] for r in rs], yerr=[0 if np.isnan(r["sd"]) else r["sd"] for r in rs],
                        marker="o", capsize=3, label=point_label(dict(zip(rest, name)), ", ") or None)
        if rest:
            ax.legend(fontsize=8)
        ax.set(xlabel=xa, ylabel="success rate (mean ± sd over seeds)", ylim=(-0.05, 1.05))
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path
