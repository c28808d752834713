"""What fewer constraint-solver iterations cost in accuracy, and what they save, on a task's
teleoperation loop (the loop that collects demonstrations: scripted operator, wave master, WA slave).

    python experiments/solver_accuracy.py [--task lift] [--envs 50] [--chunk 50] [--backend mjx|c]
        [--settings 6,8 4,4 3,4 2,4 1,4 iterations=4,ls_iterations=4,guard_condim=1]
        [--reference 30,30] [--floor 40,40] [--json out.json]

A setting is ``iterations,ls_iterations``, or any ``tasks.make(physics=...)`` override written
``key=value,...`` (``tasks.physics_text``; the scene files use 6,8 and friction on every pair). Each runs
the same ``--envs`` episodes (same keys, the task's horizon; ``rollout.run_episodes`` under
``rollout.batched``, the collection's loop) on the ``--backend`` physics (MJX by default; ``c``: mujoco C,
whose solver takes the same options) and is compared with the ``--reference`` setting, solved far tighter:

* the operator's success rate and NaN episodes;
* the end-effector's and the task object's distance from the reference trajectory, per step (mean over
  valid steps and environments, and the worst), in mm;
* physics steps per CPU-second of the second (compiled) call: a cost figure that other load disturbs less
  than wall time.

Contact-rich episodes are chaotic, so even two tight settings drift apart: ``--floor`` (a second tight
setting) against the reference is that floor. A setting is as accurate as the reference's own convergence
allows when its distance is near the floor.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

# first: importing wavejax sets XLA's flags (wavejax.env), before jax
from wavejax import rollout, tasks  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

#: the task object's position in each task's observation.
OBJECT_KEY = {"lift": "cube_pos", "door": "handle_pos"}


def run(task_name: str, physics: dict, keys, chunk: int | None, backend: str = "mjx") -> dict:
    task = tasks.make(task_name, arch="WA", physics=physics, backend=backend)
    p = task.default_params()
    actor = rollout.teleop_actor(task, p, tasks.operator(task_name))
    script = rollout.empty_script(task.spec.horizon)
    obj = OBJECT_KEY[task_name]
    chunk = rollout.default_chunk(task.backend, keys.shape[0], chunk)

    def episodes(k, sims):
        ts, recs = rollout.run_episodes(task, lambda _: (p, actor, script), k, horizon=task.spec.horizon, sims=sims)
        return {"ee": recs["obs"]["ee_pos"], "obj": recs["obs"][obj], "valid": recs["valid"],
                "success": jnp.any(recs["success"], axis=1), "nan": jnp.any(recs["nan"], axis=1)}

    fn = jax.jit(lambda k: rollout.batched(episodes, k, chunk, per_chunk=True, backend=task.backend))
    t0 = time.perf_counter()
    jax.block_until_ready(fn(keys))
    compile_s = time.perf_counter() - t0
    c0, t0 = time.process_time(), time.perf_counter()
    out = jax.tree.map(np.asarray, jax.block_until_ready(fn(keys)))
    cpu_s, wall_s = time.process_time() - c0, time.perf_counter() - t0
    ticks = keys.shape[0] * task.spec.horizon * tasks.TICKS
    return {"physics": physics, "out": out, "compile_s": compile_s - wall_s, "wall_s": wall_s, "chunk": chunk,
            "physics_steps_per_cpu_s": ticks / cpu_s, "physics_steps_per_s": ticks / wall_s}


def distance(a: dict, ref: dict) -> dict:
    both = a["out"]["valid"] & ref["out"]["valid"]
    res = {}
    for name in ("ee", "obj"):
        d = 1e3 * np.linalg.norm(a["out"][name] - ref["out"][name], axis=-1)  # (envs, T) mm
        res[f"{name}_mean_mm"] = float(d[both].mean())
        res[f"{name}_max_mm"] = float(d[both].max())
    res["success_agree"] = float(np.mean(a["out"]["success"] == ref["out"]["success"]))
    return res


def parse(s: str) -> dict:
    """``"4,4"`` (iterations, line-search iterations) or ``"iterations=4,guard_condim=1"`` -> physics."""
    if "=" in s:
        return tasks.parse_physics(s)
    it, ls = s.split(",")
    return {"iterations": int(it), "ls_iterations": int(ls)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="lift", choices=sorted(OBJECT_KEY))
    ap.add_argument("--envs", type=int, default=50)
    ap.add_argument("--chunk", type=int, default=None,
                    help="episodes run at once (default: the backend's, rollout.default_chunk: up to 50 for MJX, "
                         "one chunk per XLA device for mujoco C)")
    ap.add_argument("--backend", default="mjx", choices=("mjx", "c"),
                    help="the physics backend (wavejax.physics): mjx, or c (mujoco C)")
    ap.add_argument("--settings", nargs="+", default=["6,8", "4,4", "3,4", "2,4", "1,4"])
    ap.add_argument("--reference", default="30,30")
    ap.add_argument("--floor", default="40,40", help="a second tight setting; '' to skip")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    keys = jax.random.split(jax.random.key(args.seed), args.envs)

    ref = run(args.task, parse(args.reference), keys, args.chunk, args.backend)
    rows = []
    for s in ([args.floor] if args.floor else []) + args.settings:
        r = run(args.task, parse(s), keys, args.chunk, args.backend)
        rows.append({"setting": s, "role": "floor" if s == args.floor else "setting",
                     "success": float(r["out"]["success"].mean()), "nan": int(r["out"]["nan"].sum()),
                     **distance(r, ref), "physics_steps_per_cpu_s": r["physics_steps_per_cpu_s"],
                     "physics_steps_per_s": r["physics_steps_per_s"], "compile_s": r["compile_s"]})
        print(f"# {s}: {rows[-1]}", file=sys.stderr, flush=True)
    ref_row = {"setting": args.reference, "role": "reference", "success": float(ref["out"]["success"].mean()),
               "nan": int(ref["out"]["nan"].sum()), "physics_steps_per_cpu_s": ref["physics_steps_per_cpu_s"],
               "physics_steps_per_s": ref["physics_steps_per_s"], "compile_s": ref["compile_s"]}
    base = next(r for r in rows if r["setting"] == "6,8") if "6,8" in args.settings else None
    print(f"task {args.task}, {args.envs} teleoperation episodes to the horizon on {args.backend}, "
          f"reference iterations,ls_iterations = {args.reference}; device {jax.devices()[0].device_kind} "
          f"x{jax.local_device_count()}, {time.strftime('%Y-%m-%d')}")
    width = max(9, *(len(r["setting"]) for r in rows))
    print(f"{'setting':{width}} {'role':9} {'success':>7} {'nan':>4} {'ee mean':>8} {'ee max':>8} {'obj mean':>8} "
          f"{'obj max':>8} {'agree':>6} {'steps/cpu-s':>11} {'vs 6,8':>7}")
    for r in [ref_row] + rows:
        speed = f"{r['physics_steps_per_cpu_s'] / base['physics_steps_per_cpu_s']:>7.2f}" if base else ""
        dist = (f"{r['ee_mean_mm']:>8.2f} {r['ee_max_mm']:>8.1f} {r['obj_mean_mm']:>8.2f} {r['obj_max_mm']:>8.1f} "
                f"{r['success_agree']:>6.2f}") if "ee_mean_mm" in r else f"{'-':>8} {'-':>8} {'-':>8} {'-':>8} {'-':>6}"
        print(f"{r['setting']:{width}} {r['role']:9} {r['success']:>7.2f} {r['nan']:>4} {dist} "
              f"{r['physics_steps_per_cpu_s']:>11,.0f} {speed}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"task": args.task, "envs": args.envs, "backend": args.backend,
                       "device": jax.devices()[0].device_kind,
                       "devices": jax.local_device_count(), "date": time.strftime("%Y-%m-%d"),
                       "rows": [ref_row] + rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
