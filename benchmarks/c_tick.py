"""Where a tick of the C backend's policy loop spends its time (``wavejax.native``), on this CPU.

    python benchmarks/c_tick.py [--task lift] [--arch WA] [--batch 500] [--steps 8] [--reps 2]
                                [--profile] [--json out.json]

Each row is milliseconds of wall time per tick (2 ms of simulated time) for the whole batch, split over
the XLA host devices as evaluation splits it (one device per core by default, each with a one-thread
``mujoco.batch.Batch`` for its slice):

* ``loop``: ``native.Rollouts`` with an untrained CPU-size policy (``run.py``'s ``c-policy`` mode),
  ``--steps`` policy steps of 25 ticks, reset and batches included as an evaluation call has them;
* ``jax side``: the same loop with ``Physics.tick`` replaced by one that returns the data of its first call
  without stepping: the controller, the policy, the task's hooks and the callbacks' own cost;
* ``controller``: the architecture's controller with its kinematics, vmapped over one device's slice, in a
  scan of 25 ticks whose data depends on the carry (so XLA cannot hoist it out of the loop);
* ``physics, one batch alone`` and ``physics, all batches at once`` (one Python thread each; ``Batch.step``
  releases the GIL): ``Batch.step`` of the batches the loop ended with, with the last torques held.
  Their difference is what the cores take from each other (shared caches, or SMT siblings).

Every row is timed ``--reps`` times, alternating, and the fastest is reported (all are in the JSON): these
machines are shared, and a row's time moves by tens of percent from minute to minute. ``--profile``
adds the JAX side's ops by kind and scope (``benchmarks/kernels.py``), with one XLA device.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # run.py, kernels.py


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="lift")
    ap.add_argument("--arch", default="WA")
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--steps", type=int, default=8, help="policy steps of 25 ticks")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--profile", action="store_true", help="profile the JAX side's ops (one XLA device)")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.profile:
        os.environ["WAVEJAX_CPU_DEVICES"] = "1"

    from wavejax.cli import _setup_jax

    _setup_jax(cache=True)
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    import run as run_bench
    from wavejax import controllers, native, policy, rollout, tasks
    from wavejax.tasks.base import TICKS

    task = tasks.make(args.task, arch=args.arch)
    params = task.default_params()
    pcfg, pparams = run_bench.untrained_policy(task)
    runner = native.Rollouts(task, params, native.policy_driver(task, policy.memory(pcfg), pcfg.obs_keys),
                             horizon=args.steps)
    keys = jax.random.split(jax.random.key(0), args.batch)
    shards = rollout.shard_count(args.batch, 1, runner.devices)
    ticks = args.steps * TICKS

    real_tick = native.Physics.tick
    held: dict[int, tuple] = {}

    def held_tick(self, tau, fingers, active):
        if id(self) not in held:
            held[id(self)] = (self.fields(), self.bad.copy())
        return held[id(self)]

    def loop(tick):
        native.Physics.tick = tick
        try:
            t0 = time.perf_counter()
            r = runner.run(keys, pparams)
            return time.perf_counter() - t0, int(r["steps"].min())
        finally:
            native.Physics.tick = real_tick

    # the controller on one device's slice, fed data that moves with the carry
    width = args.batch // shards
    controller = controllers.CONTROLLERS[task.arch.controller]
    tau_limit = jnp.asarray(task.robot.tau_limit, jnp.float32)

    def controller_fn(fields):
        kin = lambda f: runner._kinematics(f)  # noqa: E731
        cmd = jnp.full((width, 6), 0.1, jnp.float32)

        def tick(cs, _):
            s = 1e-9 * cs.pos_r[:, 0]
            f = jax.tree.map(lambda x: x + s.reshape((width,) + (1,) * (x.ndim - 1)), fields)
            tau, cs = jax.vmap(lambda c, f, u: controller(params.gains, c, u, kin(f), tau_limit=tau_limit,
                                                          loop=task.loop))(cs, f, cmd)
            return cs._replace(q_posture=cs.q_posture + 1e-9 * tau), None

        cs0 = jax.vmap(lambda f: controllers.init_state(kin(f)))(fields)
        return jax.lax.scan(tick, cs0, None, length=TICKS)[0]

    loop(real_tick)  # compile
    loop(held_tick)
    held.clear()
    fields = jax.tree.map(jnp.asarray, runner._sims[0].fields())
    ctrl = jax.jit(controller_fn)
    jax.block_until_ready(ctrl(fields))

    def step_batches(sims, n=50):
        def go(s):
            for _ in range(n):
                s.batch.step(stage=mujoco.mjtStage.mjSTAGE_VEL)
        threads = [threading.Thread(target=go, args=(s,)) for s in sims]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return (time.perf_counter() - t0) / n

    rows = ("loop", "jax side", "controller", "physics, one batch alone", "physics, all batches at once")
    times = {k: [] for k in rows}
    for _ in range(args.reps):
        s, done = loop(real_tick)
        times["loop"].append(s / ticks)
        held.clear()
        s, _ = loop(held_tick)
        times["jax side"].append(s / ticks)
        t0 = time.perf_counter()
        for _ in range(10):
            jax.block_until_ready(ctrl(fields))
        # one device's slice: the devices run their controllers side by side
        times["controller"].append((time.perf_counter() - t0) / 10 / TICKS)
        times["physics, one batch alone"].append(step_batches(runner._sims[:1]))
        times["physics, all batches at once"].append(step_batches(runner._sims))

    best = {k: min(v) * 1e3 for k, v in times.items()}
    print(f"# {task.name} {args.arch}, batch {args.batch} over {shards} XLA devices ({width} each), "
          f"{args.steps} policy steps; cpu: {run_bench.cpu_name()}; code: {run_bench.code_version()}")
    print(f"{'row':32} {'ms/tick':>8} {'/ loop':>7}")
    for k, v in best.items():
        print(f"{k:32} {v:>8.3f} {v / best['loop']:>7.2f}")
    print(f"loop: {args.batch / (best['loop'] / 1e3):,.0f} physics steps/s (every episode ran the "
          f"{args.steps} steps: {done >= args.steps})")
    out = {"task": task.name, "arch": args.arch, "batch": args.batch, "shards": shards, "steps": args.steps,
           "cpu": run_bench.cpu_name(), "code": run_bench.code_version(), "best_ms_per_tick": best,
           "ms_per_tick": {k: [1e3 * x for x in v] for k, v in times.items()}}
    if args.profile:
        import kernels

        captured = []
        make = runner._step_fn

        def capture(n):
            fn = make(n)

            def call(*a):
                captured.append(a)
                return fn(*a)
            return call
        runner._step_fn = capture
        loop(held_tick)
        runner._step_fn = make
        native.Physics.tick = held_tick
        try:
            r = kernels.profile(make(shards), captured[0], reps=3, top=40)
        finally:
            native.Physics.tick = real_tick
        kernels.print_report(f"the JAX side of one policy step ({TICKS} ticks), batch {args.batch}", r)
        out["profile"] = r
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
