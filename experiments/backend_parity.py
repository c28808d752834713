"""MJX and mujoco C on the same episodes: do the two backends end them alike?

Three checks, each on both backends from the same keys, written to one JSON:

* ``operators``: the scripted teleoperator of each task (the "given policy") on N episodes; the fraction of
  episodes whose outcome (success, or not) is the same on both.
* ``replay``: Lift demonstrations collected in MJX, replayed open loop in mujoco C: how many succeed again,
  and the largest distance between the replayed and the recorded end-effector paths.
* ``latency`` (with ``--checkpoint``): a latency sweep of a trained policy on both backends, the success
  rate of every grid point side by side, with the protocol's noise (the sd over seeds).

    python experiments/backend_parity.py --episodes 100 --out results/benchmarks/backend_parity
    python experiments/backend_parity.py --checkpoint runs/quickstart/MA/last.ckpt --only latency --out DIR
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import wavejax  # noqa: F401  (first: the XLA flags)
import jax
import jax.numpy as jnp
import numpy as np

from wavejax import collect, io as wio, rollout, sweep, tasks

ROOT = Path(__file__).resolve().parents[1]


def operators(names, episodes: int, batch: int) -> dict:
    out = {}
    for name in names:
        ends = {}
        for backend in ("mjx", "c"):
            task = tasks.make(name, arch="WA", backend=backend)
            fn = collect.collect_batch_fn(task, task.default_params(), tasks.operator(name),
                                          rollout.default_chunk(backend, batch))
            success, nan, steps, why, t0 = [], [], [], [], time.perf_counter()
            for start in range(0, episodes, batch):
                keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(start, start + batch))
                ts, _ = fn(keys, collect.live_scripts(batch, task.horizon))
                success.append(np.asarray(ts.success))
                nan.append(np.asarray(ts.nan))
                steps.append(np.asarray(ts.t))
                if name == "wipe":  # how its failures ended: the arm on the table, too much force, or time
                    why.append(np.stack([np.asarray(ts.task.arm_touch), np.asarray(ts.task.overforce),
                                         np.asarray(ts.task.wiped).mean(-1)], -1))
            ends[backend] = {"success": np.concatenate(success), "nan": np.concatenate(nan),
                             "steps": np.concatenate(steps), "seconds": round(time.perf_counter() - t0, 1)}
            if why:
                w, failed = np.concatenate(why), ~ends[backend]["success"]
                ends[backend]["failures"] = {"arm_touch": int((w[failed, 0] > 0).sum()),
                                             "overforce": int((w[failed, 1] > 0).sum()),
                                             "timeout": int((failed & (ends[backend]["steps"] >= task.horizon)).sum()),
                                             "mean_wiped_when_failed": float(w[failed, 2].mean()) if failed.any()
                                             else None}
            print(name, backend, "success", ends[backend]["success"].mean(), "seconds", ends[backend]["seconds"],
                  flush=True)
        same = ends["mjx"]["success"] == ends["c"]["success"]
        out[name] = {"episodes": episodes, "same_outcome": float(same.mean()),
                     **{f"{b}_success": float(e["success"].mean()) for b, e in ends.items()},
                     **{f"{b}_nan": int(e["nan"].sum()) for b, e in ends.items()},
                     **{f"{b}_seconds": e["seconds"] for b, e in ends.items()},
                     **{f"{b}_failures": e["failures"] for b, e in ends.items() if "failures" in e},
                     **{f"{b}_mean_steps": float(e["steps"].mean()) for b, e in ends.items()},
                     "differ": np.flatnonzero(~same).tolist()}
    return out


def replay(episodes: int, batch: int) -> dict:
    task = tasks.make("lift", arch="WA", backend="mjx")
    arrays, stats = collect.collect(task, tasks.operator("lift"), episodes, batch=batch)
    c = tasks.make("lift", arch="WA", backend="c")
    r = collect.replay(c, arrays, batch=batch)
    same = collect.replay(task, arrays, batch=batch)
    return {"collected_in": "mjx", "replayed_in": "c", **r, "same_backend_max_ee_error": same["max_ee_error"],
            "same_backend_succeeded": same["succeeded"]}


def latency(checkpoint: str, values, seeds: int, envs: int) -> dict:
    rows = {}
    for backend in ("mjx", "c"):
        cfg = sweep.SweepConfig(axes=(("latency", tuple(values)),), seeds=seeds, envs=envs)
        res = sweep.sweep_checkpoints([checkpoint], cfg, backend=backend)
        rows[backend] = [{k: r[k] for k in ("latency", "mean", "sd", "nan_episodes")} for r in res["rows"]]
    within = [bool(abs(a["mean"] - b["mean"]) <= 2 * max(a["sd"], b["sd"]) / np.sqrt(seeds))
              for a, b in zip(rows["mjx"], rows["c"])]
    return {"checkpoint": checkpoint, "seeds": seeds, "envs": envs, "rows": rows,
            "within_two_standard_errors": within}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=sorted(tasks.REGISTRY), help="tasks of the operator check")
    ap.add_argument("--episodes", type=int, default=100, help="episodes of the operator and replay checks")
    ap.add_argument("--batch", type=int, default=50, help="episodes per compiled call")
    ap.add_argument("--checkpoint", default=None, help="a policy for the latency check")
    ap.add_argument("--latency", type=int, nargs="+", default=[0, 5, 10, 20], help="latencies [ticks]")
    ap.add_argument("--seeds", type=int, default=10, help="the latency check's seeds")
    ap.add_argument("--envs", type=int, default=50, help="the latency check's environments per seed")
    ap.add_argument("--only", nargs="+", default=None, choices=("operators", "replay", "latency"))
    ap.add_argument("--out", type=Path, required=True, help="folder for parity.json")
    args = ap.parse_args(argv)
    wio.check_output_dir(args.out, "--out")
    only = set(args.only or (["operators", "replay"] + (["latency"] if args.checkpoint else [])))
    result = {"command": "python " + " ".join([sys.argv[0], *(argv or sys.argv[1:])]),
              "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                       text=True).stdout.strip(),
              "machine": f"{platform.processor() or platform.machine()}, {jax.devices()[0].device_kind}",
              "date": time.strftime("%Y-%m-%d"), "jax": jax.__version__}
    if "operators" in only:
        result["operators"] = {}
        for name in args.tasks:  # written after each, so a run cut short keeps what it finished
            result["operators"].update(operators([name], args.episodes, args.batch))
            wio.write_json(args.out / "parity.json", result)
    if "replay" in only:
        result["replay"] = replay(args.episodes, args.batch)
        wio.write_json(args.out / "parity.json", result)
    if "latency" in only:
        result["latency"] = latency(args.checkpoint, args.latency, args.seeds, args.envs)
    wio.write_json(args.out / "parity.json", result)
    print(json.dumps({k: v for k, v in result.items() if k != "latency"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
