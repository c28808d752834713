"""What Lift's remaining constraint rows cost: MJX's own step (``run.py``'s ``physics`` mode) of the scene at
4 + 4 iterations with frictionless guards, and of copies of it with one group of rows taken out.

    python benchmarks/rows_probe.py [--batch 500] [--chunk 50] [--steps 4] [--json out.json]

A speed probe only: each variant changes the Panda (the Panda of docs/spec.md §9 has joint limits and ``frictionloss``
0.1), so none is offered as a setting, and none is checked for accuracy. It says how much of the CPU loop
target (docs/performance.md#constraint-rows) is in reach by cutting the robot's own rows:

* ``no arm limits``: the seven arm joints unlimited (7 of the 9 limit rows);
* ``no arm frictionloss``: the seven rows of the arm's dry joint friction;
* ``both``.

(Elliptic cones, 3 rows a frictional contact instead of 4, are not among them: MJX 3.17 does not implement
them next to the frictionless, condim-1 guard contacts.)

Runs in one process over all CPU cores as XLA host devices (``WAVEJAX_CPU_DEVICES`` overrides), like
``run.py``; prints one row per variant with the constraint rows, physics steps/s (wall and per CPU-second)
and the ratio to the first row.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # run.py

BASE = {"iterations": 4, "ls_iterations": 4, "guard_condim": 1}


def no_arm_limits(m):
    m.jnt_limited[:7] = 0


def no_arm_frictionloss(m):
    m.dof_frictionloss[:7] = 0.0


VARIANTS = {
    "4 + 4, guard_condim 1": (),
    "no arm limits": (no_arm_limits,),
    "no arm frictionloss": (no_arm_frictionloss,),
    "both": (no_arm_limits, no_arm_frictionloss),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--chunk", type=int, default=50)
    ap.add_argument("--steps", type=int, default=4, help="policy steps per timed call (x25 ticks)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from wavejax import tasks  # first: importing wavejax sets XLA's flags (wavejax.env), before jax
    import jax
    import mujoco
    from mujoco import mjx

    import run as run_bench
    from wavejax.physics import mjx as mjx_physics
    from wavejax.tasks import base, lift

    rows = []
    for name, patches in VARIANTS.items():
        model = tasks.mj_model("lift", BASE)
        for patch in patches:
            patch(model)
        task = base.build(lift.make_spec(model), model, arch="WA", backend="mjx")
        nefc = mjx_physics.constraint_rows(mjx.make_data(task.model))
        r = run_bench.bench_wavejax(task, "physics", args.batch, args.steps, args.chunk)
        r.update(variant=name, rows=nefc, devices=jax.local_device_count())
        rows.append(r)
        print(f"# {name}: {nefc} rows, {r['physics_steps_per_s']:,.0f} physics steps/s", file=sys.stderr, flush=True)
    machine = {"cpu": run_bench.cpu_name(), "cores": os.cpu_count(), "devices": jax.local_device_count(),
               "mujoco": mujoco.__version__, "date": time.strftime("%Y-%m-%d"), "batch": args.batch,
               "chunk": args.chunk, "steps_per_call": args.steps, "physics": BASE}
    print(f"machine: {machine}")
    print(f"{'variant':24} {'rows':>5} {'phys steps/s':>13} {'steps/cpu-s':>11} {'x first':>8} "
          f"{'x first/cpu-s':>13} {'compile s':>9} {'NaN':>4}")
    first = rows[0]
    for r in rows:
        print(f"{r['variant']:24} {r['rows']:>5} {r['physics_steps_per_s']:>13,.0f} {r['physics_steps_per_cpu_s']:>11,.0f} "
              f"{r['physics_steps_per_s'] / first['physics_steps_per_s']:>8.2f} "
              f"{r['physics_steps_per_cpu_s'] / first['physics_steps_per_cpu_s']:>13.2f} {r['compile_s']:>9.1f} "
              f"{r['nan_rollouts']:>4}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
