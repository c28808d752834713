"""Where a Lift policy fails: each rollout of a checkpoint sorted into the phase it stopped in.

    python experiments/lift_failures.py CKPT [--envs 20] [--backend auto|mjx|c] [--json out.json]

Runs the checkpoint on the first ``--envs`` environments of the protocol's seed 0 (``evaluate.env_keys``),
recording every step (``rollout.run_episodes``, on ``--backend``: auto is mujoco C on a CPU, MJX on a
GPU), and reports per environment: the closest approach of the gripper to the cube, the first step the
policy commanded "close", the gripper-to-cube distance then, and the highest the cube got. Each failure gets one phase:

* ``never reached``: the gripper never came within ``--reach`` (2 cm) of the cube's centre;
* ``reached, never closed``: it came close but the policy never commanded "close";
* ``closed, not lifted``: it closed (anywhere) but the cube never rose past the success height.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

# first: importing wavejax sets XLA's flags (wavejax.env), before jax
from wavejax import evaluate, physics as physics_lib, rollout, tasks
from wavejax.config import load_policy
import jax  # noqa: E402
import numpy as np  # noqa: E402


def phases(ckpt: str, envs: int, reach: float = 0.02, backend: str = "auto") -> list[dict]:
    tcfg, pcfg, pparams = load_policy(ckpt)
    if tcfg.task != "lift":
        raise ValueError(f"checkpoint {ckpt} is of task {tcfg.task!r}; this script reads Lift rollouts")
    task = tasks.make("lift", arch=tcfg.arch, backend=backend)
    params = task.default_params()
    actor = rollout.policy_actor(task, params, pcfg)
    # the batch at once: environment i in simulation i (the ids mujoco C's backend keeps them under)
    run = jax.jit(lambda k: rollout.run_episodes(task, lambda _: (params, actor, pparams), k))
    ts, rec = run(evaluate.env_keys(1, envs))
    valid, grip = np.asarray(rec["valid"]), np.asarray(rec["gripper"])
    dist = np.linalg.norm(np.asarray(rec["obs"]["gripper_to_cube"]), axis=-1)
    cube_z = np.asarray(rec["obs"]["cube_pos"])[..., 2]
    out = []
    for i in range(envs):
        v = valid[i]
        closed = np.flatnonzero((grip[i] > 0) & v)
        row = {"env": i, "success": bool(ts.success[i]), "nan": bool(ts.nan[i]), "steps": int(v.sum()),
               "min_dist": round(float(dist[i][v].min()), 4),
               "first_close": int(closed[0]) if len(closed) else None,
               "dist_at_close": round(float(dist[i][closed[0]]), 4) if len(closed) else None,
               "max_cube_rise": round(float(cube_z[i][v].max() - cube_z[i][0]), 4)}
        row["phase"] = ("success" if row["success"] else "nan" if row["nan"] else
                        "never reached" if row["min_dist"] > reach else
                        "reached, never closed" if not len(closed) else "closed, not lifted")
        out.append(row)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--envs", type=int, default=20)
    ap.add_argument("--reach", type=float, default=0.02, help="closest approach that counts as reached [m]")
    ap.add_argument("--backend", default="auto", choices=physics_lib.CHOICES,
                    help="where the physics runs (wavejax.physics): auto (mujoco C on a CPU, MJX on a GPU), mjx or c")
    ap.add_argument("--json")
    args = ap.parse_args()
    rows = phases(args.checkpoint, args.envs, args.reach, args.backend)
    print(f"{'env':>4} {'phase':24} {'min dist':>8} {'close at':>8} {'dist then':>9} {'cube rise':>9}")
    for r in rows:
        then = "" if r["dist_at_close"] is None else f"{r['dist_at_close']:.3f}"
        print(f"{r['env']:>4} {r['phase']:24} {r['min_dist']:8.3f} {str(r['first_close']):>8} {then:>9} "
              f"{r['max_cube_rise']:9.3f}")
    counts = Counter(r["phase"] for r in rows)
    print("  ".join(f"{k}: {v}" for k, v in sorted(counts.items())))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"checkpoint": args.checkpoint, "rows": rows, "counts": counts}, f, indent=2)


if __name__ == "__main__":
    main()
