"""Lift's loop with the physics in MJX and in mujoco C (``wavejax.native``), side by side in one process.

    python benchmarks/c_physics.py [--batch 500] [--steps 8] [--reps 3] [--physics KEY=VALUE ...] [--json out.json]

The same reset states (``task.reset`` of the same keys), ``--steps`` policy steps of 25 ticks. Rows:

* ``mjx loop``: wavejax's own ``task.step`` with a held wave command (a 10 cm/s descent), MJX physics with
  the controller fused in, spread over the XLA host devices by ``rollout.batched`` as evaluation does;
* ``mjx policy loop``: ``run.py``'s ``policy`` mode, ``rollout.policy_actor`` with an untrained CPU-size net;
* ``c loop``: the held command through ``native.Rollouts`` (the ``--backend c`` of evaluation): each tick
  the controller vmapped in JAX, then one step of a ``mujoco.batch.Batch``. Two layouts: one XLA device with
  one Batch on all threads, and one XLA device per core, each with its own one-thread Batch for its slice
  (``shard_map``), so that one core's controller overlaps the other core's physics;
* ``c policy loop``: the same with the policy choosing each step's command and gripper (the net and params
  of ``mjx policy loop``);
* ``c physics``: a ``native.Physics`` stepped with the reset pose's gravity torques held, no JAX: the floor
  under the C loops.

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

    from wavejax.cli import _setup_jax

    _setup_jax(cache=False)
    import jax
    import jax.numpy as jnp
    import numpy as np

    import mujoco
    from run import bench_wavejax, cpu_name, untrained_policy
    from wavejax import native, policy, rollout, tasks
    from wavejax.tasks.base import TICKS

    physics = tasks.parse_physics(args.physics)
    task = tasks.make("lift", arch=args.arch, physics=physics)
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

    # --- the C loops: native.Rollouts, held or with the policy
    ndev = jax.local_device_count()
    layouts = [(1, args.nthread)] + ([(ndev, 1)] if ndev > 1 and n % ndev == 0 else [])
    for with_policy in (False, True):
        if with_policy:
            memory, act_input, keys_obs = policy.memory(pcfg), pparams, pcfg.obs_keys
        else:
            memory, act_input, keys_obs = policy.window_memory(pcfg.context, lambda a, w, m: a), wave, policy.obs_keys_for(task, task.arch.name)
        for devices, nthread in layouts:
            runner = native.Rollouts(task, p, native.policy_driver(task, memory, keys_obs), horizon=steps,
                                     devices=devices, nthread=nthread)
            t0 = time.perf_counter()
            runner.run(keys, act_input)     # compiles
            first = time.perf_counter() - t0
            times = []
            for _ in range(args.reps):
                t0 = time.perf_counter()
                out = runner.run(keys, act_input)
                times.append(time.perf_counter() - t0)
            run_s = min(times)
            what = "c policy loop (cpu net)" if with_policy else "c loop"
            row(f"{what} ({devices} XLA device{'s' * (devices > 1)}, {devices} x {nthread}-thread Batch)",
                run_s, first - run_s, devices)
            warned = out["warnings"].any(-1)
            rows[-1].update(run_s_reps=times, c_warned_sims=int(warned.sum()), c_unstable=int(out["nan"].sum()))
            if not with_policy and mjx_qpos is not None:
                one = runner.run(keys, act_input, horizon=1)["qpos"]
                rows[-1]["agreement"] = {
                    "arm_diff_first_step_max_rad": float(np.abs(one - mjx_qpos[0])[:, arm].max()),
                    "arm_diff_last_step_max_rad": float(np.abs(out["qpos"] - mjx_qpos[1])[:, arm].max()),
                    "cube_diff_last_step_max_m": float(np.abs(out["qpos"] - mjx_qpos[1])[:, cube].max()),
                    "arm_travel_median_rad": float(np.median(np.abs(mjx_qpos[1] - mjx_qpos[0])[:, arm].max(1)))}

    # --- C physics alone: the reset pose's gravity torques held, fingers open
    ts0 = jax.jit(jax.vmap(task.reset, in_axes=(None, 0)))(p, keys)
    qpos, ctrl = np.asarray(ts0.data.qpos), np.asarray(ts0.data.ctrl)
    fields = native.episode_fields_fn(task)(ts0.episode)
    fingers = np.asarray(jax.vmap(task.finger_target)(ts0.gripper))
    active = np.ones(n, bool)
    read, model = native.data_fields(task, with_force=False), native.c_model(task)  # what the loop returns
    times = []
    for _ in range(args.reps):
        sim = native.Physics(task, qpos, ctrl, fields, read, model, nthread=args.nthread)
        tau = sim.fields()["qfrc_bias"][:, task.robot.arm_dof]
        t0 = time.perf_counter()
        for _ in range(steps * TICKS):
            sim.tick(tau, fingers, active)
        times.append(time.perf_counter() - t0)
    row(f"c physics (1 x {args.nthread}-thread Batch, no JAX)", min(times), 0.0, 0)
    rows[-1].update(run_s_reps=times, c_warned_sims=int(sim.warnings().any(-1).sum()))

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
