"""Lift's loop with the physics in MJX and in mujoco C (the two physics backends), side by side in one process.

    python benchmarks/c_physics.py [--batch 500] [--steps 8] [--reps 3] [--physics KEY=VALUE ...] [--json out.json]

The same reset states (``task.reset`` of the same keys), ``--steps`` policy steps of 25 ticks. Rows:

* ``mjx loop``: wavejax's own ``task.step`` with a held wave command (a 10 cm/s descent), MJX physics with
  the controller fused in, spread over the XLA host devices by ``rollout.batched`` as evaluation does;
* ``mjx policy loop``: ``run.py``'s ``policy`` mode, ``rollout.policy_actor`` with an untrained CPU-size net;
* ``c loop``: the held command on the task built with the mujoco C backend (``tasks.make(...,
  backend="c")``), through evaluation's loop (``rollout.run_until_done_batch`` of a
  ``rollout.memory_actor`` whose memory returns the held command, under ``rollout.batched``): each tick
  the controller vmapped in JAX, then one step of a ``mujoco.batch.Batch`` per chunk. Two layouts: one
  chunk on one XLA device, its Batch on ``--nthread`` threads, and one chunk per XLA device, each with
  its own one-thread Batch for its slice (``shard_map``), so that one core's controller overlaps the
  other core's physics;
* ``c policy loop``: the same with the policy choosing each step's command and gripper
  (``rollout.policy_actor``, the net and params of ``mjx policy loop``);
* ``c physics``: the C backend's simulations (``task.physics.sims``, a ``physics.mujoco_c.Simulations``)
  started by the task's reset and then ticked from Python (``Simulations.tick``) with the reset pose's
  gravity torques held, no JAX: the floor under the C loops.

The C rows include the reset and building the batches, as an evaluation call does; each is timed
``--reps`` times and the fastest is reported (all are in the JSON). The held loops are checked against each
other (``--steps`` and one step): the arm's joints and the cube's position at the end, C against MJX
(float64 against float32, and two solvers' contacts, so a small difference grows). ``--c-only`` skips the
MJX rows (and so the check), for A/B runs of the controller.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # run.py

#: the wave held by every row: a slow descent, u = sqrt(b/2) * xd (for xd_e = 10 cm/s down, f = 0)
DESCENT = 0.1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--chunk", type=int, default=50, help="the MJX loop's chunk (rollout.batched)")
    ap.add_argument("--steps", type=int, default=8, help="policy steps of 25 ticks")
    ap.add_argument("--reps", type=int, default=3, help="timed runs of each C row; the fastest is reported")
    ap.add_argument("--nthread", type=int, default=os.cpu_count() or 1, help="threads of the one-device C batch")
    ap.add_argument("--arch", default="WA", help="architecture (MA, WA, WA_OSC, WA_INT, WA_FORCE)")
    ap.add_argument("--physics", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--c-only", action="store_true",
                    help="the C rows alone (no MJX rows, so no agreement check): for A/B runs of the controller")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.batch % args.chunk:
        raise SystemExit(f"--batch = {args.batch} must be a multiple of --chunk = {args.chunk}")

    # first: importing wavejax sets XLA's flags (wavejax.env), before jax
    from wavejax import policy, rollout, tasks
    import jax
    import jax.numpy as jnp
    import numpy as np

    import mujoco
    from run import bench_wavejax, cpu_name, untrained_policy
    from wavejax.tasks.base import TICKS

    physics = tasks.parse_physics(args.physics)
    task = tasks.make("lift", arch=args.arch, physics=physics, backend="mjx")
    task_c = tasks.make("lift", arch=args.arch, physics=physics, backend="c")
    sims = task_c.physics.sims  # the C backend's simulations (physics.mujoco_c.Simulations)
    p = task.default_params()
    b = p.gains.b
    wave = jnp.concatenate([jnp.array([0.0, 0.0, -DESCENT]) * jnp.sqrt(b[:3] / 2), jnp.zeros(4)])  # gripper: hold
    keys = jax.random.split(jax.random.key(0), args.batch)
    n, steps, rows = args.batch, args.steps, []
    arm, cube = task.robot.arm_qpos, slice(9, 12)  # the cube's free joint: its position

    def row(backend, run_s, compile_s, devices):
        rate = n * steps * TICKS / run_s
        rows.append({"task": "lift", "backend": backend, "batch": n, "devices": devices, "steps": steps,
                     "physics_steps_per_s": rate, "env_steps_per_s": rate / TICKS, "run_s": run_s,
                     "compile_s": compile_s})
        print(f"# {backend}: {rate:,.0f} physics steps/s", file=sys.stderr, flush=True)

    def use_threads(nthread):
        """Make the C backend's next batches run on ``nthread`` threads (``Simulations.nthread``, by default
        the CPUs shared among the XLA devices)."""
        sims.nthread = lambda: nthread

    def warned_sims():
        """Simulations of the current groups that MuJoCo C raised a warning for."""
        return int(sum(g.warnings().any(-1).sum() for g in sims.groups.values()))

    # --- the MJX loop: wavejax's own step under rollout.batched, qpos after the first and the last step
    def mjx_episode(key):
        ts = task.step(p, task.reset(p, key), wave)
        first = ts.data.qpos
        ts = jax.lax.fori_loop(1, steps, lambda i, ts: task.step(p, ts, wave), ts)
        return first, ts.data.qpos

    mjx_qpos = None
    if not args.c_only:
        mjx_run = jax.jit(lambda k: rollout.batched(mjx_episode, k, args.chunk))
        t0 = time.perf_counter()
        jax.block_until_ready(mjx_run(keys))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        mjx_qpos = [np.asarray(q) for q in jax.block_until_ready(mjx_run(keys))]
        run_s = time.perf_counter() - t0
        row("mjx loop (task.step)", run_s, first - run_s, rollout.shard_count(n // args.chunk, args.chunk))

        # --- the MJX policy loop: run.py's policy mode (wavejax's policy_actor, an untrained CPU-size net)
        r = bench_wavejax(task, "policy", n, steps, args.chunk)
        row("mjx policy loop (policy_actor, cpu net)", r["run_s"], r["compile_s"], r["shards"])
    pcfg, pparams = untrained_policy(task)

    def c_loop(actor, chunk):
        """Jitted ``(keys, actor input, horizon) -> (qpos, nan)`` of evaluation's loop on the C backend."""
        def run(keys, act_input, horizon):
            def one(k, sim_ids):
                ts = rollout.run_until_done_batch(task_c, lambda _: (p, actor, act_input), k, horizon=horizon,
                                                  sims=sim_ids)
                return ts.data.qpos, ts.nan
            return rollout.batched(one, keys, chunk, per_chunk=True, backend=task_c.backend)
        return jax.jit(run)

    # --- the C loops: evaluation's loop on the C backend, held or with the policy
    ndev = jax.local_device_count()
    layouts = [(1, args.nthread)] + ([(ndev, 1)] if ndev > 1 and n % ndev == 0 else [])
    held = rollout.memory_actor(task_c, p, policy.window_memory(pcfg.context, lambda a, w, m: a),
                                policy.obs_keys_for(task_c, task_c.arch.name))
    for with_policy in (False, True):
        actor, act_input = (rollout.policy_actor(task_c, p, pcfg), pparams) if with_policy else (held, wave)
        for devices, nthread in layouts:
            use_threads(nthread)
            runner = c_loop(actor, n // devices)  # one chunk per device
            horizon = jnp.int32(steps)            # traced: the one-step check below runs the same program
            t0 = time.perf_counter()
            jax.block_until_ready(runner(keys, act_input, horizon))     # compiles
            first = time.perf_counter() - t0
            times = []
            for _ in range(args.reps):
                t0 = time.perf_counter()
                qpos, nan = jax.block_until_ready(runner(keys, act_input, horizon))
                times.append(time.perf_counter() - t0)
            run_s = min(times)
            what = "c policy loop (cpu net)" if with_policy else "c loop"
            row(f"{what} ({devices} XLA device{'s' * (devices > 1)}, {devices} x {nthread}-thread Batch)",
                run_s, first - run_s, devices)
            rows[-1].update(run_s_reps=times, c_warned_sims=warned_sims(), c_unstable=int(np.asarray(nan).sum()))
            if not with_policy and mjx_qpos is not None:
                qpos = np.asarray(qpos)
                one = np.asarray(runner(keys, act_input, jnp.int32(1))[0])
                rows[-1]["agreement"] = {
                    "arm_diff_first_step_max_rad": float(np.abs(one - mjx_qpos[0])[:, arm].max()),
                    "arm_diff_last_step_max_rad": float(np.abs(qpos - mjx_qpos[1])[:, arm].max()),
                    "cube_diff_last_step_max_m": float(np.abs(qpos - mjx_qpos[1])[:, cube].max()),
                    "arm_travel_median_rad": float(np.median(np.abs(mjx_qpos[1] - mjx_qpos[0])[:, arm].max(1)))}

    # --- C physics alone: the simulations the task's reset starts (one Batch of the whole batch), ticked from
    # Python with the reset pose's gravity torques held and the fingers open
    use_threads(args.nthread)
    reset = jax.jit(jax.vmap(task_c.reset, in_axes=(None, 0, 0)))
    ids = jnp.arange(n, dtype=jnp.int32)
    rb = task_c.robot
    times = []
    for _ in range(args.reps):
        ts0 = jax.block_until_ready(reset(p, keys, ids))  # starts the simulations
        d = ts0.data
        ctrl = np.zeros((n, task_c.mj_model.nu), np.float32)
        ctrl[:, rb.arm_ctrl] = np.asarray(d.view["qfrc_bias"])[:, rb.arm_dof]
        if len(rb.finger_ctrl):
            ctrl[:, rb.finger_ctrl] = np.asarray(jax.vmap(task_c.finger_target)(ts0.gripper))[:, None]
        x = np.concatenate([np.asarray(d.sim, np.float32)[:, None], np.asarray(d.gen, np.float32)[:, None],
                            np.ones((n, 1), np.float32), ctrl], axis=1)  # sim id, start, active, controls
        t0 = time.perf_counter()
        for _ in range(steps * TICKS):
            sims.tick(x)
        times.append(time.perf_counter() - t0)
    row(f"c physics (1 x {args.nthread}-thread Batch, no JAX)", min(times), 0.0, 0)
    rows[-1].update(run_s_reps=times, c_warned_sims=warned_sims())
    del sims.nthread

    base = rows[0]["physics_steps_per_s"]
    for r in rows:
        r["ratio_to_first_row"] = r["physics_steps_per_s"] / base
    meta = {"cpu": cpu_name(), "cores": os.cpu_count(), "jax": jax.__version__, "mujoco": mujoco.__version__,
            "xla_devices": ndev, "physics": physics, "arch": args.arch, "date": time.strftime("%Y-%m-%d"),
            "command": "python benchmarks/c_physics.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    print(f"# {meta['cpu']}, {meta['cores']} cores, {ndev} XLA devices, mujoco {meta['mujoco']}, "
          f"physics {physics or 'scene'}, {steps} policy steps")
    print(f"{'backend':<60} {'batch':>6} {'physics/s':>10} {'env/s':>8} {'ratio':>6} {'compile s':>9}")
    for r in rows:
        print(f"{r['backend']:<60} {r['batch']:>6} {r['physics_steps_per_s']:>10,.0f} {r['env_steps_per_s']:>8,.0f} "
              f"{r['ratio_to_first_row']:>6.2f} {r['compile_s']:>9.1f}")
    warned = {r["backend"]: r["c_warned_sims"] for r in rows if r.get("c_warned_sims")}
    print(f"# simulations MuJoCo C warned about: {warned or 'none'}")
    for r in rows:
        if "agreement" in r:
            print(f"# {r['backend']} against MJX: " + ", ".join(f"{k} {v:.1e}" for k, v in r["agreement"].items()))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"meta": meta, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
