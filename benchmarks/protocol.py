"""Time the paper's evaluation protocol: every task x architecture, 10 seeds x 50 environments each.

    python benchmarks/protocol.py [--tasks lift door wipe] [--archs MA WA WA_OSC WA_INT]
                                  [--seeds 10] [--envs 50] [--chunk N] [--size paper|cpu]
                                  [--horizon-scale 1.0] [--physics iterations=4 ...] [--backend mjx|c|auto]
                                  [--attention window|stream] [--json out.json]

Each evaluation is ``wavejax.evaluate.evaluate`` (the function ``wavejax evaluate`` calls) on a randomly
initialised policy of the paper's size for that task (``--size cpu`` for the small one), at the
task's own horizon, with the paper's window attention or (``--attention stream``) the cached stream
variant (``wavejax.policy``), which computes one step a policy step instead of a 60-step window. It is
called twice: the first call's time is compile + run, the second is the steady-state time, and the jit
cache must not grow on the repeat. A random policy rarely succeeds, so its
episodes run towards the horizon (``mean_steps`` says how far they got): close to the worst case for a
trained policy, whose episodes stop once every one in the batch is done.

``--backend`` is the physics backend the task is built with (``tasks.make(..., backend=...)``,
``wavejax.physics``): ``mjx`` (the default), ``c`` (mujoco C: the CPU's cores, every task), or ``auto``
(C on a CPU, MJX elsewhere); the chunks are ``rollout.default_chunk``'s for the backend unless
``--chunk``. Prints one row per evaluation and the totals (compile and steady state apart); ``--json``
keeps them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def device_name() -> str:
    """The accelerator's kind, or on a CPU its model and core count (what a result is quoted with)."""
    import jax

    d = jax.devices()[0]
    if d.platform == "cpu":
        from run import cpu_name

        return f"{cpu_name()}, {os.cpu_count()} cores"
    return getattr(d, "device_kind", d.platform)


def evaluate_random(task_name: str, arch: str, size: str, seeds: int, envs: int, chunk: int | None,
                    horizon_scale: float, physics: dict | None = None, backend: str = "mjx",
                    attention: str = "window") -> dict:
    """One evaluation of a random policy, twice; ``chunk`` None: ``rollout.default_chunk`` of the task's
    backend."""
    import jax

    from wavejax import evaluate, policy, rollout, tasks

    task = tasks.make(task_name, arch=arch, physics=physics, backend=backend)
    p = task.default_params()
    keys = policy.obs_keys_for(task, arch)
    sizes = tasks.model_size(task_name, size)
    pcfg = policy.PolicyConfig(arch=arch, obs_keys=keys, dropout=0.0, action_dim=7 if task.has_gripper else 6,
                               attention=attention, **sizes)
    obs = jax.eval_shape(task.reset, p, jax.random.key(0)).obs
    pparams = policy.init(pcfg, jax.random.key(1), sum(obs[k].shape[-1] for k in keys))
    horizon = max(1, int(round(task.horizon * horizon_scale)))
    cfg = evaluate.EvalConfig(seeds=seeds, envs=envs, chunk=rollout.default_chunk(task.backend, seeds * envs, chunk),
                              horizon=horizon)
    fn = evaluate.make_eval_fn(task, p, pcfg, cfg.chunk, cfg.horizon)
    first = evaluate.evaluate(task, pcfg, pparams, cfg, params=p, eval_fn=fn)
    again = evaluate.evaluate(task, pcfg, pparams, cfg, params=p, eval_fn=fn)
    if fn._cache_size() != 1:
        raise RuntimeError(f"{task_name} {arch}: recompiled on a repeated call (cache size {fn._cache_size()})")
    return {"task": task_name, "arch": arch, "backend": task.backend, "size": size, "attention": attention,
            "rollouts": cfg.rollouts, "horizon": horizon,
            "chunk": cfg.chunk, "first_s": first["seconds"], "steady_s": again["seconds"],
            "compile_s": round(first["seconds"] - again["seconds"], 2), "mean_steps": again["mean_steps"],
            "nan_episodes": again["nan_episodes"], "successes": again["successes"],
            "physics_steps_per_s": again["mean_steps"] * cfg.rollouts * 25 / max(again["seconds"], 1e-9)}


def main(argv=None) -> int:
    import run as run_bench  # benchmarks/run.py: stdlib only at import

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["lift", "door", "wipe"])
    ap.add_argument("--archs", nargs="+", default=["MA", "WA", "WA_OSC", "WA_INT"])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--envs", type=int, default=50)
    ap.add_argument("--chunk", type=int, default=None,
                    help="vmap width (the batch runs in chunks of this; default the backend's, rollout.default_chunk: "
                    "on an accelerator and for mujoco C one chunk per device, and for MJX on a CPU up to 50, since "
                    "a 500-wide rollout there stopped using the CPU and hung, "
                    "docs/performance.md#cpu-devices-and-chunks)")
    ap.add_argument("--size", default="paper", choices=["paper", "cpu"])
    ap.add_argument("--horizon-scale", type=float, default=1.0, help="fraction of each task's horizon")
    ap.add_argument("--physics", nargs="*", default=[], metavar="KEY=VALUE",
                    help="solver options to override (tasks.PHYSICS_OPTIONS), e.g. iterations=4 ls_iterations=4")
    ap.add_argument("--backend", default="mjx", choices=("mjx", "c", "auto"),
                    help="the task's physics backend (wavejax.physics): mjx, c (mujoco C), or auto (c on a CPU)")
    ap.add_argument("--attention", default="window", choices=run_bench.ATTENTIONS,
                    help="the policy's attention (wavejax.policy): the paper's window, or the cached stream variant")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from wavejax import tasks  # first: importing wavejax sets XLA's flags (wavejax.env), before jax
    import jax

    physics = tasks.parse_physics(args.physics)

    rows = []
    header = f"{'task':5} {'arch':7} {'rollouts':>8} {'horizon':>7} {'steps':>7} {'compile s':>9} " \
             f"{'steady s':>8} {'physics steps/s':>15}"
    from run import code_version

    code = code_version()  # once: the JSON is rewritten after every evaluation
    print(f"# device: {device_name()} ({jax.default_backend()}), host {platform.node()}, jax {jax.__version__}, "
          f"code {code}, {args.attention} attention")
    print(header, flush=True)
    for t in args.tasks:
        for a in args.archs:
            r = evaluate_random(t, a, args.size, args.seeds, args.envs, args.chunk, args.horizon_scale, physics,
                                args.backend, args.attention)
            r["physics"] = physics
            rows.append(r)
            print(f"{t:5} {a:7} {r['rollouts']:>8} {r['horizon']:>7} {r['mean_steps']:>7.0f} {r['compile_s']:>9.1f} "
                  f"{r['steady_s']:>8.1f} {r['physics_steps_per_s']:>15,.0f}", flush=True)
            if args.json:  # progressively, so a run cut short keeps what it measured
                _dump(args, rows, code)
    total = {"compile_s": sum(r["compile_s"] for r in rows), "steady_s": sum(r["steady_s"] for r in rows),
             "rollouts": sum(r["rollouts"] for r in rows)}
    print(f"total: {total['rollouts']} rollouts, steady state {total['steady_s']:.1f} s, "
          f"compile {total['compile_s']:.1f} s")
    if args.json:
        _dump(args, rows, code, total)
    return 0


def _dump(args, rows, code, total=None):
    import jax

    meta = {"device": device_name(), "backend": jax.default_backend(), "jax": jax.__version__, "code": code,
            "date": time.strftime("%Y-%m-%d"), "command": "python benchmarks/protocol.py " + " ".join(sys.argv[1:])}
    tmp = args.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump({"meta": meta, "rows": rows, "total": total}, f, indent=2)
    os.replace(tmp, args.json)


if __name__ == "__main__":
    sys.exit(main())
