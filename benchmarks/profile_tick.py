"""Where a Lift physics tick spends its time on MJX: each stage of a tick (``wavejax.tasks.base``: the
backend's ``sense``, the controller, then ``advance``; here MJX's stages one by one) timed alone, vmapped.

    python benchmarks/profile_tick.py [--batch 500] [--reps 25]

Each stage is jitted as ``vmap`` over a batch of mid-episode states and repeated ``reps`` times in a
``fori_loop`` (so dispatch is amortised); the per-tick cost of the stage is the process CPU time over reps x batch (CPU time, not wall time,
so that other load on a shared machine disturbs it less; with one XLA device it is also the wall time on an
idle machine).
The state comes from a few policy steps of the Lift task (gripper closing on the cube: contacts active).
"""

from __future__ import annotations

import argparse
import os
import time

# One XLA device: the stages are timed on states that rollout.batched would otherwise spread over several
# host devices, next to a model batch on one, which jit refuses to mix. Set before wavejax is imported, which
# sets XLA's flags (wavejax.env).
os.environ.setdefault("WAVEJAX_CPU_DEVICES", "1")

# first: importing wavejax sets XLA's flags (wavejax.env), before jax
from wavejax import controllers, robot as robot_lib, rollout, tasks  # noqa: E402
from wavejax.physics import mjx as mjx_physics  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from mujoco import mjx  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--reps", type=int, default=25)
    ap.add_argument("--task", default="lift")
    ap.add_argument("--chunk", type=int, default=50)
    ap.add_argument("--only", nargs="*", default=None, help="substrings of the stage names to time")
    args = ap.parse_args()

    task = tasks.make(args.task, arch="WA", backend="mjx")
    p = task.default_params()
    rb = task.robot
    keys = jax.random.split(jax.random.key(0), args.batch)
    action = jnp.array([0.0, 0.0, -0.5, 0.0, 0.0, 0.0, 1.0])

    def state(k):
        s = task.reset(p, k)
        return jax.lax.fori_loop(0, 3, lambda i, s: task.step(p, s, action), s)

    ts = jax.block_until_ready(jax.jit(lambda k: rollout.batched(state, k, args.chunk))(keys))
    m_ep = jax.vmap(task.spec.episode_model, in_axes=(None, 0))(task.model, ts.episode)
    d = ts.data
    tau_limit = jnp.asarray(rb.tau_limit, jnp.float32)
    controller = controllers.CONTROLLERS[task.arch.controller]

    def ctrl_stage(m, d, cs):
        kin = robot_lib.kinematics(m, rb, d)
        tau, _ = controller(p.gains, cs, jnp.zeros(6), kin, tau_limit=tau_limit, loop=task.loop)
        return d.replace(ctrl=d.ctrl.at[rb.arm_ctrl].set(tau))

    def solve(m, d):
        return mjx.solve(m, d) if mjx_physics.constraint_rows(d) else d.replace(qacc=d.qacc_smooth)

    stages = {
        "fwd_position (kinematics, com, crb, collision, constraint rows)": lambda m, d, cs: mjx.fwd_position(m, d),
        "fwd_velocity": lambda m, d, cs: mjx.fwd_velocity(m, d),
        "controller (kinematics, full_m, wave impedance)": ctrl_stage,
        "fwd_actuation": lambda m, d, cs: mjx.fwd_actuation(m, d),
        "fwd_acceleration": lambda m, d, cs: mjx.fwd_acceleration(m, d),
        "solve (constraint solver)": lambda m, d, cs: solve(m, d),
        "euler": lambda m, d, cs: mjx.euler(m, d),
    }
    # Sub-stages of fwd_position, to split collision from the smooth dynamics.
    from mujoco.mjx._src import collision_driver, constraint, smooth
    stages.update({
        "  .kinematics": lambda m, d, cs: smooth.kinematics(m, d),
        "  .com_pos": lambda m, d, cs: smooth.com_pos(m, d),
        "  .camlight": lambda m, d, cs: smooth.camlight(m, d),
        "  .crb": lambda m, d, cs: smooth.crb(m, d),
        "  .factor_m": lambda m, d, cs: smooth.factor_m(m, d),
        "  .collision": lambda m, d, cs: collision_driver.collision(m, d),
        "  .make_constraint": lambda m, d, cs: constraint.make_constraint(m, d),
        "  .transmission": lambda m, d, cs: smooth.transmission(m, d),
    })
    if args.only:
        stages = {k: v for k, v in stages.items() if any(s in k for s in args.only)}
    print(f"batch {args.batch}, chunk {args.chunk}, {args.reps} reps, {jax.device_count()} devices", flush=True)
    total = 0.0
    for name, f in stages.items():
        def rep(m, d, cs, f=f):
            return jax.lax.fori_loop(0, args.reps, lambda i, dd: f(m, dd, cs), d)
        fn = jax.jit(lambda m, d, cs, rep=rep: rollout.batched(lambda a: rep(*a), (m, d, cs), args.chunk))
        t0 = time.perf_counter()
        jax.block_until_ready(fn(m_ep, d, ts.ctrl))
        c = time.perf_counter() - t0
        t0 = time.process_time()  # CPU time: robust to other load on a shared machine
        jax.block_until_ready(fn(m_ep, d, ts.ctrl))
        r = time.process_time() - t0
        us = r / (args.reps * args.batch) * 1e6
        if not name.startswith("  ."):
            total += us
        print(f"{name:66} {us:8.2f} us CPU/env-tick  (compile {c:5.1f} s)", flush=True)
    print(f"{'sum of top-level stages':66} {total:8.2f} us CPU/env-tick  -> {1e6 / total:,.0f} physics steps per CPU-s")


if __name__ == "__main__":
    main()
