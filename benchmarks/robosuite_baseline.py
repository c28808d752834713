"""The paper's own platform as a baseline: robosuite's environment of a task, one environment, its OSC_POSE
arm controller at 20 Hz over 500 Hz physics, stepped with random actions. Prints one JSON line.

    python benchmarks/robosuite_baseline.py lift [--steps 200] [--warmup 50]

It imports neither wavejax nor JAX, so it runs in whichever interpreter has robosuite: robosuite 1.5.1 fails
with the mujoco 4 that wavejax needs (an assertion on the joint types while it builds Lift), so it may have
to live in a virtual environment of its own with an older mujoco. ``benchmarks/run.py --robosuite-python``
runs it there. Exits 3 when robosuite is not importable: robosuite is never a dependency.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time

#: wavejax task -> robosuite environment
ENVS = {"lift": "Lift", "door": "Door", "wipe": "Wipe"}


def controller_config():
    """The default OSC_POSE arm controller, in robosuite 1.5's composite form or 1.4's."""
    try:
        from robosuite.controllers import load_composite_controller_config
    except ImportError:
        from robosuite.controllers import load_controller_config

        return load_controller_config(default_controller="OSC_POSE")
    return load_composite_controller_config(controller="BASIC", robot="Panda")


def measure(task: str, steps: int, warmup: int, seed: int = 0) -> dict:
    """Physics steps per wall and per CPU second over ``steps`` environment steps, after ``warmup`` (numba
    compiles robosuite's kernels on their first calls)."""
    import mujoco
    import numpy as np
    import robosuite

    env = robosuite.make(ENVS[task], robots="Panda", controller_configs=controller_config(), has_renderer=False,
                         has_offscreen_renderer=False, use_camera_obs=False, control_freq=20, horizon=10**9,
                         ignore_done=True)
    substeps = int(round(env.control_timestep / env.model_timestep))
    env.reset()
    rng = np.random.default_rng(seed)
    low, high = env.action_spec
    for _ in range(warmup):
        env.step(rng.uniform(low, high))
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        env.step(rng.uniform(low, high))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"robosuite": robosuite.__version__, "mujoco": mujoco.__version__, "env": ENVS[task],
            "controller": "OSC_POSE", "python": sys.executable, "env_steps": steps, "substeps": substeps,
            "model_timestep": env.model_timestep, "wall_s": wall, "cpu_s": cpu,
            "physics_steps_per_s": steps * substeps / wall, "physics_steps_per_cpu_s": steps * substeps / cpu}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("task", choices=sorted(ENVS))
    ap.add_argument("--steps", type=int, default=200, help="timed environment steps (x25 physics steps)")
    ap.add_argument("--warmup", type=int, default=50, help="untimed environment steps first")
    args = ap.parse_args(argv)
    if importlib.util.find_spec("robosuite") is None:
        print(f"robosuite is not importable from {sys.executable}", file=sys.stderr)
        return 3
    print(json.dumps(measure(args.task, args.steps, args.warmup)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
