"""Where a tick of the C backend's policy loop spends its time (``wavejax.physics.mujoco_c``), on this CPU.

    python benchmarks/c_tick.py [--task lift] [--arch WA] [--batch 500] [--steps 8] [--reps 2]
                                [--profile] [--json out.json]

Each row is milliseconds of wall time per tick (2 ms of simulated time) for the whole batch, split over
the XLA host devices as evaluation splits it (``rollout.default_chunk``: one chunk per device, one device
per core by default, each chunk's simulations one ``mujoco.batch.Batch`` on the device's share of threads):

* ``loop``: evaluation's loop on the task built with the C backend (``rollout.run_until_done_batch`` of
  ``rollout.policy_actor`` under ``rollout.batched``; ``run.py``'s ``c-policy`` mode) with an untrained
  CPU-size policy, ``--steps`` policy steps of 25 ticks, reset and batches included as an evaluation call
  has them;
* ``jax side``: the same loop with ``physics.mujoco_c.Group.step`` (a group's tick in C) replaced by one
  that returns the data of its first call without stepping: the controller, the policy, the task's hooks
  and the callbacks' own cost;
* ``controller``: the architecture's controller with its kinematics, vmapped over one device's slice, in a
  scan of 25 ticks whose data depends on the carry (so XLA cannot hoist it out of the loop);
* ``physics, one batch alone`` and ``physics, all batches at once`` (one Python thread each; ``Batch.step``
  releases the GIL): ``Batch.step`` of the batches the loop ended with, with the last controls held.
  Their difference is what the cores take from each other (shared caches, or SMT siblings).

Every row is timed ``--reps`` times, alternating, and the fastest is reported (all are in the JSON): these
machines are shared, and a row's time moves by tens of percent from minute to minute. ``--profile``
adds the JAX side's ops by kind and scope (``benchmarks/kernels.py``) over the whole loop with the physics
held, with one XLA device.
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

    import wavejax  # XLA flags first (wavejax.env), then jax

    wavejax.env.enable_cache()
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    import run as run_bench
    from wavejax import controllers, robot as robot_lib, rollout, tasks
    from wavejax.physics import mujoco_c
    from wavejax.tasks.base import TICKS

    task = tasks.make(args.task, arch=args.arch, backend="c")
    sims = task.physics.sims
    params = task.default_params()
    pcfg, pparams = run_bench.untrained_policy(task)
    actor = rollout.policy_actor(task, params, pcfg)
    chunk = rollout.default_chunk(task.backend, args.batch)
    shards = rollout.shard_count(args.batch // chunk, chunk, backend=task.backend)

    def episodes(keys, sim_ids, pparams):
        ts = rollout.run_until_done_batch(task, lambda _: (params, actor, pparams), keys, horizon=args.steps,
                                          sims=sim_ids)
        return ts.t

    runner = jax.jit(lambda keys, pp: rollout.batched(lambda k, s: episodes(k, s, pp), keys, chunk,
                                                      per_chunk=True, backend=task.backend))
    keys = jax.random.split(jax.random.key(0), args.batch)
    ticks = args.steps * TICKS

    real_step = mujoco_c.Group.step
    held: dict[int, np.ndarray] = {}

    def held_step(self, ctrl, active):
        if id(self) not in held:
            held[id(self)] = self.rows()
        return held[id(self)]

    def loop(step):
        mujoco_c.Group.step = step
        try:
            t0 = time.perf_counter()
            steps = jax.block_until_ready(runner(keys, pparams))
            return time.perf_counter() - t0, int(np.asarray(steps).min())
        finally:
            mujoco_c.Group.step = real_step

    # the controller on one device's slice, fed data that moves with the carry
    width = chunk
    controller = controllers.CONTROLLERS[task.arch.controller]
    tau_limit = jnp.asarray(task.robot.tau_limit, jnp.float32)

    def kin(f):
        """The controller's kinematics of one simulation's fields, as the loop's tick computes them."""
        d = mujoco_c.CData(f, f, jnp.int32(0), jnp.int32(0), jnp.bool_(False))
        return robot_lib.kinematics(task.model, task.robot, d, task.physics.arm_mass(task.model, task.robot, d))

    def controller_fn(fields):
        cmd = jnp.full((width, 6), 0.1, jnp.float32)

        def tick(cs, _):
            s = 1e-9 * cs.pos_r[:, 0]
            f = jax.tree.map(lambda x: x + s.reshape((width,) + (1,) * (x.ndim - 1)), fields)
            tau, cs = jax.vmap(lambda c, f, u: controller(params.gains, c, u, kin(f), tau_limit=tau_limit,
                                                          loop=task.loop))(cs, f, cmd)
            return cs._replace(q_posture=cs.q_posture + 1e-9 * tau), None

        cs0 = jax.vmap(lambda f: controllers.init_state(kin(f)))(fields)
        return jax.lax.scan(tick, cs0, None, length=TICKS)[0]

    loop(real_step)  # compile
    loop(held_step)
    held.clear()
    groups = lambda: list(sims.groups.values())  # noqa: E731  (the batches of the last loop, one per device)
    first = groups()[0]
    fields = jax.vmap(lambda r: sims.layout.unpack(r)[0])(jnp.asarray(first.rows()))
    ctrl = jax.jit(controller_fn)
    jax.block_until_ready(ctrl(fields))

    def step_batches(batches, n=50):
        def go(g):
            for _ in range(n):
                g.batch.step(stage=mujoco.mjtStage.mjSTAGE_VEL)
        threads = [threading.Thread(target=go, args=(g,)) for g in batches]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return (time.perf_counter() - t0) / n

    rows = ("loop", "jax side", "controller", "physics, one batch alone", "physics, all batches at once")
    times = {k: [] for k in rows}
    for _ in range(args.reps):
        s, done = loop(real_step)
        times["loop"].append(s / ticks)
        held.clear()
        s, _ = loop(held_step)
        times["jax side"].append(s / ticks)
        t0 = time.perf_counter()
        for _ in range(10):
            jax.block_until_ready(ctrl(fields))
        # one device's slice: the devices run their controllers side by side
        times["controller"].append((time.perf_counter() - t0) / 10 / TICKS)
        times["physics, one batch alone"].append(step_batches(groups()[:1]))
        times["physics, all batches at once"].append(step_batches(groups()))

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

        held.clear()
        mujoco_c.Group.step = held_step
        try:
            r = kernels.profile(runner, (keys, pparams), reps=3, top=40)
        finally:
            mujoco_c.Group.step = real_step
        kernels.print_report(f"the JAX side of the loop ({args.steps} policy steps of {TICKS} ticks, physics held), "
                             f"batch {args.batch}", r)
        out["profile"] = r
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
