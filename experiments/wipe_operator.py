"""The scripted Wipe operator over many seeds: success rate binned by the sampled sliding friction.

    python experiments/wipe_operator.py [--episodes 256] [--batch 64] [--backend auto|mjx|c] [--json out.json]

Runs the collecting program (``collect.collect_batch_fn``: operator, wave master, task; on ``--backend``,
auto being mujoco C on a CPU and MJX on a GPU) on episode keys ``fold_in(key(seed), i)``, as ``wavejax
collect`` does, and prints the success rate per friction bin, the failure causes and the wall time.
"""

from __future__ import annotations

import argparse
import json
import time

# first: importing wavejax sets XLA's flags (wavejax.env), before jax
from wavejax import collect, physics, rollout, tasks
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

BINS = (0.0, 0.05, 0.15, 0.3, 0.5, 10.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--horizon", type=int, default=None, help="policy steps; the task's default if unset")
    ap.add_argument("--chunk", type=int, default=None,
                    help="episodes run at once inside a batch (default: the backend's, rollout.default_chunk)")
    ap.add_argument("--backend", default="auto", choices=physics.CHOICES,
                    help="where the physics runs (wavejax.physics): auto (mujoco C on a CPU, MJX on a GPU), mjx or c")
    args = ap.parse_args()
    task = tasks.make("wipe", arch="WA", horizon=args.horizon, backend=args.backend)
    params = task.default_params()
    chunk = rollout.default_chunk(task.backend, args.batch, args.chunk)
    fn = collect.collect_batch_fn(task, params, tasks.operator("wipe"), chunk)
    scripts = collect.live_scripts(args.batch, task.horizon)
    root = jax.random.key(args.seed)
    cols = {k: [] for k in ("friction", "success", "wiped", "arm_touch", "overforce", "nan", "steps")}
    t0 = time.perf_counter()
    for start in range(0, args.episodes, args.batch):
        keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.arange(start, start + args.batch))
        ts, _ = fn(keys, scripts)
        cols["friction"].append(np.asarray(ts.episode.friction[:, 0]))
        cols["success"].append(np.asarray(ts.success))
        cols["wiped"].append(np.asarray(ts.task.wiped).mean(1))
        cols["arm_touch"].append(np.asarray(ts.task.arm_touch))
        cols["overforce"].append(np.asarray(ts.task.overforce))
        cols["nan"].append(np.asarray(ts.nan))
        cols["steps"].append(np.asarray(ts.t))
        print(f"{start + args.batch} episodes, {time.perf_counter() - t0:.0f} s", flush=True)
    seconds = time.perf_counter() - t0
    c = {k: np.concatenate(v) for k, v in cols.items()}
    rows = []
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        sel = (c["friction"] >= lo) & (c["friction"] < hi)
        if sel.any():
            rows.append({"friction": [lo, hi], "episodes": int(sel.sum()), "success": float(c["success"][sel].mean()),
                         "mean_wiped": float(c["wiped"][sel].mean())})
    ok = c["success"]
    out = {"episodes": int(len(ok)), "success": float(ok.mean()), "seconds": round(seconds, 1),
           "horizon": task.horizon, "batch": args.batch, "chunk": chunk, "backend": task.backend,
           "device": str(jax.devices()[0]),
           "arm_touch": int(c["arm_touch"].sum()), "overforce": int(c["overforce"].sum()), "nan": int(c["nan"].sum()),
           "mean_steps_success": float(c["steps"][ok].mean()) if ok.any() else None, "bins": rows,
           "per_episode": {k: np.round(v.astype(float), 4).tolist() for k, v in c.items()}}
    print(f"{'sliding friction':>18} {'episodes':>8} {'success':>8} {'wiped':>6}")
    for r in rows:
        print(f"{r['friction'][0]:8.2f} - {r['friction'][1]:<7.2f} {r['episodes']:8d} {r['success']:8.3f} {r['mean_wiped']:6.3f}")
    print(json.dumps({k: v for k, v in out.items() if k not in ("bins", "per_episode")}))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
