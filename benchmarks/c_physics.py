"""What Lift's CPU loop runs at with the physics stepped in mujoco C and the controller and policy kept in JAX.

    python benchmarks/c_physics.py [--batch 500] [--steps 8] [--reps 3] [--physics KEY=VALUE ...] [--json out.json]

A probe for benchmarks/NOTES.md §10.3 and §11, not a backend: wavejax's tasks step MJX. One process, the
same reset states (``task.reset`` of the same keys), ``--steps`` policy steps of 25 ticks. Rows:

* ``mjx loop``: wavejax's own ``task.advance`` with a held wave command (a 10 cm/s descent), MJX physics
  with the controller fused in, spread over the XLA host devices by ``rollout.batched`` as evaluation does;
* ``mjx policy loop``: ``run.py``'s ``policy`` mode, ``rollout.policy_actor`` with an untrained CPU-size net;
* ``c loop``: the held command again, one jitted policy step of 25 ticks: each tick the same controller
  function (``controllers.CONTROLLERS``) vmapped over the batch in JAX, then an ``io_callback`` that writes
  the torques into a ``mujoco.batch.Batch`` (one MjData a simulation), steps it once and brings back, at
  the new state, what ``robot.kinematics`` and the observation read. Per-episode cube size and mass go into
  the batch's model fields. Two layouts: one XLA device with one Batch on all threads, and one XLA device
  per core, each with its own one-thread Batch for its slice (``shard_map``), so that one core's controller
  overlaps the other core's physics;
* ``c policy loop``: the same with the policy choosing each step's command and gripper as
  ``policy_actor`` does (the same net and params as ``mjx policy loop``), from Lift's observation;
* ``c physics``: the Batch stepped with the torques held, no JAX: the floor under the C loops.

The C rows are cheap to repeat: each is timed ``--reps`` times and the fastest is reported (all are in the
JSON). The held loops are checked against each other: the TCP position after the first and the last
policy step, C against MJX (float64 against float32, and two solvers' contacts, so a small difference
grows). What the C loop leaves out, and a backend would need: the contact wrench (``force``, which Lift's
policies do not observe by default; zero here), Door's and Wipe's hooks (Wipe's per-tick task update reads
contacts), the NaN check, and MuJoCo C's own warnings (it resets a simulation whose accelerations blow up).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any, NamedTuple

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # run.py

#: the wave held by every row: a slow descent, u = sqrt(b/2) * xd (for xd_e = 10 cm/s down, f = 0)
DESCENT = 0.1


def mass_gather(mj_model, dofs):
    """Indices into MjData.M (CSR, the lower triangle) of the dense (len(dofs), len(dofs)) block."""
    import numpy as np

    where = {}
    for i in range(mj_model.nv):
        a, n = mj_model.M_rowadr[i], mj_model.M_rownnz[i]
        for k in range(a, a + n):
            j = int(mj_model.M_colind[k])
            where[(i, j)] = where[(j, i)] = k
    return np.array([[where[(int(i), int(j))] for j in dofs] for i in dofs])


class CPhysics:
    """A ``mujoco.batch.Batch`` of the task's model, set to reset states, read as ``robot.kinematics`` needs."""

    def __init__(self, task, ts, nthread: int):
        import jax
        import mujoco
        import numpy as np
        from mujoco import batch as mj_batch

        m, rb = task.mj_model, task.robot
        n = ts.data.qpos.shape[0]
        self.b = mj_batch.Batch(m, nsim=n, nthread=nthread, persistent=True)
        # The episode's model, from the task's own hook: every MjModel array it changes goes into the batch's
        # per-simulation fields. No set_const, as the MJX path recomputes no derived constants either.
        self.expanded = []
        m_ep = jax.vmap(task.spec.episode_model, in_axes=(None, 0))(task.model, ts.episode)
        for path, value in jax.tree_util.tree_flatten_with_path(m_ep)[0]:
            name = jax.tree_util.keystr(path)[1:]
            base = getattr(m, name, None) if name.isidentifier() else None
            value = np.asarray(value)
            if isinstance(base, np.ndarray) and value.shape == (n,) + base.shape and \
                    not np.array_equal(value, np.broadcast_to(base.astype(value.dtype), value.shape)):
                self.b.expand(name)[...] = value
                self.expanded.append(name)
        self.b.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        self.b.qpos = np.asarray(ts.data.qpos, np.float64)
        self.b.qvel = 0.0
        self.ctrl = self.b.bind("ctrl")
        self.ctrl[:] = np.asarray(ts.data.ctrl, np.float64)
        self.b.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)
        self.stage = mujoco.mjtStage.mjSTAGE_VEL
        self.views = {k: self.b.bind(k) for k in ("qpos", "qvel", "xpos", "xquat", "site_xpos", "site_xmat", "cdof",
                                                     "subtree_com", "M", "qfrc_bias")}
        self.rb, self.arm_ctrl = rb, np.asarray(rb.arm_ctrl)
        self.mass_idx = mass_gather(m, rb.arm_dof)

    def fields(self) -> dict:
        """What ``robot.kinematics`` and the observation read, every simulation at its current state, float32."""
        import numpy as np

        v, rb = self.views, self.rb
        f = {"pos": v["site_xpos"][:, rb.tcp_site], "xmat": v["site_xmat"][:, rb.tcp_site],
             "cdof": v["cdof"], "subtree_com": v["subtree_com"],
             "mass": v["M"][:, self.mass_idx], "bias": v["qfrc_bias"][:, rb.arm_dof],
             "q": v["qpos"][:, rb.arm_qpos], "qd": v["qvel"][:, rb.arm_dof],
             "qpos": v["qpos"], "xpos": v["xpos"], "xquat": v["xquat"], "site_xpos": v["site_xpos"],
             "site_xmat": v["site_xmat"]}
        return {k: np.ascontiguousarray(x, np.float32) for k, x in f.items()}

    def warned(self) -> int:
        """Simulations MuJoCo C has warned about (a bad-acceleration warning comes with a reset of the data)."""
        return int((self.b.warning[..., 1] > 0).any(-1).sum())

    def tick(self, tau, fingers):
        """Write the arm torques (n, 7) and finger targets (n,), step once, return the fields at the new state."""
        self.ctrl[:, self.arm_ctrl] = tau
        self.ctrl[:, self.rb.finger_ctrl] = fingers[:, None]
        self.b.step(stage=self.stage)
        return self.fields()


class CData(NamedTuple):
    """The ``mjx.Data`` fields that ``robot.tcp_jacobian`` and Lift's ``observe`` hook read, from the C batch."""

    xpos: Any
    xquat: Any
    site_xpos: Any
    site_xmat: Any
    qpos: Any
    cdof: Any
    subtree_com: Any


def c_data(f) -> CData:
    return CData(**{k: f[k] for k in CData._fields})


def kinematics_from(rb, f):
    """``robot.Kinematics`` of one simulation from :meth:`CPhysics.fields`, as ``robot.kinematics`` builds it."""
    from wavejax import robot, spatial

    jac = robot.tcp_jacobian(rb, c_data(f))
    return robot.Kinematics(pos=f["pos"], quat=spatial.mat_to_quat(f["xmat"].reshape(3, 3)), twist=jac @ f["qd"],
                            jac=jac, mass=f["mass"], bias=f["bias"], q=f["q"], qd=f["qd"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--chunk", type=int, default=50, help="the MJX loop's chunk (rollout.batched)")
    ap.add_argument("--steps", type=int, default=8, help="policy steps of 25 ticks")
    ap.add_argument("--reps", type=int, default=3, help="timed runs of each C row; the fastest is reported")
    ap.add_argument("--nthread", type=int, default=os.cpu_count() or 1, help="threads of the C batch")
    ap.add_argument("--arch", default="WA", choices=("WA", "WA_INT"), help="a wave-impedance architecture")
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
    from jax.experimental import io_callback

    import mujoco
    from run import bench_wavejax, cpu_name, untrained_policy
    from wavejax import controllers, policy, robot, rollout, spatial, tasks
    from wavejax.tasks.base import GRIPPER_RATE, TICKS, hold_or_ramp

    physics = tasks.parse_physics(args.physics)
    task = tasks.make("lift", arch=args.arch, physics=physics)
    p = task.default_params()
    b = p.gains.b
    command = jnp.concatenate([jnp.array([0.0, 0.0, -DESCENT]) * jnp.sqrt(b[:3] / 2), jnp.zeros(3)])
    keys = jax.random.split(jax.random.key(0), args.batch)
    n, steps, rows = args.batch, args.steps, []

    def row(backend, run_s, compile_s, devices):
        rate = n * steps * TICKS / run_s
        rows.append({"task": "lift", "backend": backend, "batch": n, "devices": devices, "steps": steps,
                     "physics_steps_per_s": rate, "env_steps_per_s": rate / TICKS, "run_s": run_s,
                     "compile_s": compile_s})
        print(f"# {backend}: {rate:,.0f} physics steps/s", file=sys.stderr, flush=True)

    # --- the MJX loop: wavejax's own advance under rollout.batched, positions after each step
    def mjx_episode(key):
        ts = task.reset(p, key)

        def body(ts, _):
            ts, _, _ = task.advance(p, ts, jnp.float32(0.0), lambda ss, cs, k: (command, ss), ())
            return ts, ts.data.site_xpos[task.robot.tcp_site]

        return jax.lax.scan(body, ts, None, length=steps)[1]

    mjx_pos = None
    if not args.c_only:
        mjx_run = jax.jit(lambda k: rollout.batched(mjx_episode, k, args.chunk))
        t0 = time.perf_counter()
        jax.block_until_ready(mjx_run(keys))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        mjx_pos = np.asarray(jax.block_until_ready(mjx_run(keys)))      # (n, steps, 3)
        run_s = time.perf_counter() - t0
        row("mjx loop (task.advance)", run_s, first - run_s, rollout.shard_count(n // args.chunk, args.chunk))

        # --- the MJX policy loop: run.py's policy mode (wavejax's policy_actor, an untrained CPU-size net)
        r = bench_wavejax(task, "policy", n, steps, args.chunk)
        row("mjx policy loop (policy_actor, cpu net)", r["run_s"], r["compile_s"], r["shards"])
    pcfg, pparams = untrained_policy(task)

    # --- the C loops
    ts0 = jax.jit(jax.vmap(task.reset, in_axes=(None, 0)))(p, keys)
    rb, spec = task.robot, task.spec
    controller = controllers.CONTROLLERS[task.arch.controller]
    tau_limit = jnp.asarray(rb.tau_limit, jnp.float32)
    prev_key = task.arch.action_obs[0]
    hold = hold_or_ramp(task.arch.interpolate)

    def control(cs, f, command):
        return controller(p.gains, cs, command, kinematics_from(rb, f), tau_limit=tau_limit, loop=task.loop)

    def observe(f, means, prev):
        """``build``'s observation of one simulation from C fields (the contact wrench left at zero: Lift's
        policies do not observe it by default), then the policy's own last action as ``policy_actor`` sets it."""
        d = c_data(f)
        obs = {"ee_pos": f["pos"], "ee_quat": spatial.mat_to_quat(f["xmat"].reshape(3, 3)), "force": jnp.zeros(6),
               "prev_u": means["u"], "prev_v": means["v"], "prev_xd_r": means["xd_r"],
               "gripper_qpos": f["qpos"][rb.finger_qpos]}
        obs.update(spec.observe(task.model, d, None, ()))
        return policy.flatten_obs({**obs, prev_key: prev}, pcfg.obs_keys)

    def c_loop(shards: int, nthread: int, with_policy: bool):
        """``(run, the batches it steps)`` of the C loop over ``shards`` XLA devices, each stepping its own
        slice of the batch in its own ``Batch`` of ``nthread`` threads: with 2 shards of 1 thread, one core
        computes a slice's controller while the other steps the other slice's physics. ``with_policy``: the
        policy picks each step's command and gripper, as ``policy_actor`` does; else the held descent."""
        sims = []  # the batches the jitted step's callbacks step: fresh ones for each run
        width = n // shards

        def host_tick(shard, tau, fingers):
            return sims[int(shard)].tick(tau, fingers)

        shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct((width,) + x.shape[1:], x.dtype),
                              CPhysics(task, jax.tree.map(lambda x: x[:1], ts0), 1).fields())

        def step(carry, pparams):
            cs, f, buf, mask, old, gripper, means = carry
            if with_policy:
                obs = jax.vmap(observe)(f, means, old)
                buf = jnp.concatenate([buf[:, 1:], obs[:, None]], 1)
                mask = jnp.concatenate([mask[:, 1:], jnp.ones((width, 1), bool)], 1)
                action = jax.vmap(lambda o, m: policy.act(pcfg, pparams, o, m))(buf, mask)
                new, grip = action[:, :6], action[:, 6]
            else:
                new, grip = jnp.broadcast_to(command, (width, 6)), jnp.zeros(width)
            gripper = jnp.clip(gripper + GRIPPER_RATE * jnp.sign(grip), -1.0, 1.0)
            fingers = robot.FINGER_OPEN * 0.5 * (1.0 - gripper)
            shard = jax.lax.axis_index("batch") if shards > 1 else jnp.int32(0)

            def tick(carry, k):
                cs, f = carry
                cmd = jax.vmap(lambda o, nw: hold((o, nw), None, k)[0])(old, new)
                tau, cs = jax.vmap(control)(cs, f, cmd)
                return (cs, io_callback(host_tick, shapes, shard, tau, fingers)), (cs.u, cs.v, cs.xd_r)

            (cs, f), (u, v, xd_r) = jax.lax.scan(tick, (cs, f), jnp.arange(TICKS, dtype=jnp.float32))
            means = {"u": u.mean(0), "v": v.mean(0), "xd_r": xd_r.mean(0)}
            return cs, f, buf, mask, new, gripper, means

        if shards > 1:
            mesh = jax.sharding.Mesh(np.array(jax.local_devices()[:shards]), ("batch",))
            spec_b, spec_r = jax.sharding.PartitionSpec("batch"), jax.sharding.PartitionSpec()
            step = jax.shard_map(step, mesh=mesh, in_specs=(spec_b, spec_r), out_specs=spec_b, check_vma=False)
        step = jax.jit(step)

        def run():
            sims[:] = [CPhysics(task, jax.tree.map(lambda x: x[i * width:(i + 1) * width], ts0), nthread)
                       for i in range(shards)]
            f = jax.tree.map(lambda *xs: np.concatenate(xs), *[s.fields() for s in sims])
            cs = jax.vmap(controllers.init_state)(jax.vmap(lambda f: kinematics_from(rb, f))(f))
            zero = jnp.zeros((n, 6))
            obs_dim = pparams["norm"]["obs_mean"].shape[0]
            carry = (cs, f, jnp.zeros((n, pcfg.context, obs_dim)), jnp.zeros((n, pcfg.context), bool), zero,
                     ts0.gripper, {"u": zero, "v": zero, "xd_r": zero})
            out, t0 = [], time.perf_counter()
            for _ in range(steps):
                carry = jax.block_until_ready(step(carry, pparams))
                out.append(np.asarray(carry[1]["pos"]))
            return np.stack(out, 1), time.perf_counter() - t0, carry

        return run, sims

    ndev = jax.local_device_count()
    layouts = [(1, args.nthread)] + ([(ndev, 1)] if ndev > 1 and n % ndev == 0 else [])
    for with_policy in (False, True):
        for shards, nthread in layouts:
            run, sims = c_loop(shards, nthread, with_policy)
            _, first, _ = run()     # compiles
            times = []
            for _ in range(args.reps):
                c_pos, run_s, carry = run()
                times.append(run_s)
            run_s = min(times)
            what = "c policy loop (cpu net)" if with_policy else "c loop"
            row(f"{what} ({shards} XLA device{'s' * (shards > 1)}, {shards} x {nthread}-thread Batch)",
                run_s, first - run_s, shards)
            rows[-1]["run_s_reps"] = times
            rows[-1]["c_warned_sims"] = sum(sim.warned() for sim in sims)
            if not with_policy and mjx_pos is not None:
                diff = np.linalg.norm(c_pos - mjx_pos, axis=-1)   # (n, steps) [m]
                rows[-1]["agreement"] = {
                    "tcp_diff_first_step_max_m": float(diff[:, 0].max()),
                    "tcp_diff_last_step_max_m": float(diff[:, -1].max()),
                    "tcp_diff_last_step_median_m": float(np.median(diff[:, -1])),
                    "tcp_travel_median_m": float(np.median(np.linalg.norm(mjx_pos[:, -1] - mjx_pos[:, 0], axis=-1)))}
            if not with_policy:
                cs, f = carry[:2]

    # --- C physics alone, the last held loop's torques held
    tau = np.asarray(jax.jit(jax.vmap(control, in_axes=(0, 0, None)))(cs, f, command)[0])
    sim = CPhysics(task, ts0, args.nthread)
    fingers = np.asarray(robot.FINGER_OPEN * 0.5 * (1.0 - ts0.gripper))
    times = []
    for _ in range(args.reps):
        t0 = time.perf_counter()
        for _ in range(steps * TICKS):
            sim.tick(tau, fingers)
        times.append(time.perf_counter() - t0)
    row(f"c physics (1 x {args.nthread}-thread Batch, no JAX)", min(times), 0.0, 0)
    rows[-1].update(run_s_reps=times, c_warned_sims=sim.warned())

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
            print(f"# {r['backend']} against MJX, TCP position [m]: "
                  + ", ".join(f"{k[4:-2]} {v:.1e}" for k, v in r["agreement"].items()))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"meta": meta, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
