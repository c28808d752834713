"""Task throughput (Lift by default, --task wipe): wavejax's full tick (physics + wave controller) at several batch sizes, next to native
mujoco C stepping the same model open loop (physics only) on the same machine, in the same run.

    python benchmarks/bench_lift.py [--batches 1 64 500] [--steps 4] [--json out.json]

Prints a table; the ratio column is wavejax physics steps/s over mujoco C's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

from wavejax.cli import set_xla_flags  # noqa: E402

set_xla_flags()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import rollout as mj_rollout  # noqa: E402

from wavejax import rollout, tasks  # noqa: E402
from wavejax.tasks import TICKS  # noqa: E402


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def bench_wavejax(task, batch: int, steps: int, chunk: int):
    p = task.default_params()
    keys = jax.random.split(jax.random.key(0), batch)
    action = jnp.array([0.3, 0.0, -0.3, 0.0, 0.0, 0.0, -1.0])

    def episode(key):
        s = task.reset(p, key)
        s = jax.lax.fori_loop(0, steps, lambda i, s: task.step(p, s, action), s)
        return s.obs["ee_pos"]

    fn = jax.jit(lambda k: rollout.batched(episode, k, min(chunk, batch)))
    keys = jax.device_put(keys)
    t0 = time.perf_counter()
    jax.block_until_ready(fn(keys))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(fn(keys))
    run_s = time.perf_counter() - t0
    return batch * steps * TICKS / run_s, compile_s


def bench_mujoco_c(mj_model, batch: int, nstep: int, nthread: int):
    data = [mujoco.MjData(mj_model) for _ in range(nthread)]
    state0 = np.zeros((batch, mujoco.mj_stateSize(mj_model, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
    mujoco.mj_forward(mj_model, data[0])
    mujoco.mj_getState(mj_model, data[0], state0[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state0[:] = state0[0]
    ctrl = np.zeros((batch, nstep, mj_model.nu))
    with mj_rollout.Rollout(nthread=nthread) as r:
        r.rollout(mj_model, data, state0, ctrl)  # warm up
        t0 = time.perf_counter()
        r.rollout(mj_model, data, state0, ctrl)
        dt = time.perf_counter() - t0
    return batch * nstep / dt


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 500])
    ap.add_argument("--steps", type=int, default=4, help="policy steps per timed call (x25 ticks)")
    ap.add_argument("--chunk", type=int, default=250)
    ap.add_argument("--json", default=None)
    ap.add_argument("--task", default="lift", help="registered task name")
    args = ap.parse_args()

    task = tasks.make(args.task, arch="WA")
    nthread = os.cpu_count() or 1
    c_rate = bench_mujoco_c(task.mj_model, 64, 500, nthread)
    rows = []
    for batch in args.batches:
        rate, compile_s = bench_wavejax(task, batch, args.steps, args.chunk)
        rows.append({"task": args.task, "backend": "mjx", "device": str(jax.devices()[0]), "batch": batch,
                     "physics_steps_per_s": rate, "env_steps_per_s": rate / TICKS,
                     "ratio_to_mujoco_c": rate / c_rate, "compile_s": compile_s})
    rows.append({"task": args.task, "backend": f"mujoco C rollout, {nthread} threads, physics only",
                 "device": "cpu", "batch": 64, "physics_steps_per_s": c_rate, "env_steps_per_s": c_rate / TICKS,
                 "ratio_to_mujoco_c": 1.0, "compile_s": 0.0})
    machine = {"cpu": cpu_name(), "cores": os.cpu_count(), "jax": jax.__version__, "mujoco": mujoco.__version__,
               "date": time.strftime("%Y-%m-%d"), "xla_flags": os.environ.get("XLA_FLAGS", "")}
    print(f"machine: {machine}")
    print(f"{'task':6} {'backend':44} {'batch':>6} {'phys steps/s':>13} {'env steps/s':>12} {'ratio':>7} {'compile s':>9}")
    for r in rows:
        print(f"{r['task']:6} {r['backend'][:44]:44} {r['batch']:>6} {r['physics_steps_per_s']:>13,.0f} "
              f"{r['env_steps_per_s']:>12,.1f} {r['ratio_to_mujoco_c']:>7.3f} {r['compile_s']:>9.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
