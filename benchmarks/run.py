"""Throughput of wavejax's batched rollouts next to mujoco C's own rollout, for any registered task.

    python benchmarks/run.py [--tasks lift ...] [--batches 1 64 500] [--devices 1 2]
                             [--modes teleop policy] [--repeats 3 [--interleave]] [--json out.json] [--plot out.png]
                             [--robosuite-python PATH] [--robosuite-steps 200]

Prints ONE table: task, backend, device, batch, physics steps/s, env steps/s, ratio to the baseline measured
in the same run (mujoco C stepping the same model open loop, physics only, on all cores through
``mujoco.rollout``) and compile seconds; and, last, physics steps per CPU-second of the process (a
figure that other load on a shared machine disturbs far less than wall time: compare it across runs).
Where robosuite is importable (by this interpreter, or by ``--robosuite-python``'s), the paper's own platform
is a second baseline, measured in the same run: its environment of the task, one environment, its OSC_POSE
controller (``benchmarks/robosuite_baseline.py``), and the table gains a column of ratios to it. Modes:

* ``teleop``: the collection loop on MJX, a scripted operator (``tasks.operator``) moving the wave master,
  physics and the controller fused in every 2 ms tick (``rollout.teleop_actor``);
* ``policy``: the evaluation loop on MJX, a randomly initialised policy (``--policy-size``: the ``cpu``
  size, or ``paper``, the paper's size for the task) (``rollout.policy_actor``) deciding every 20 Hz step,
  then the same 25 fused ticks. Next to ``teleop`` (no network) it shows what the policy costs;
* ``physics``: MJX alone, ``mjx.step`` 25 times a step, from the task's own reset states (the episodes
  the other modes start) with the arm's motors holding the reset pose's gravity torques and the fingers
  open: the same model and contacts without the controller, the policy or the task's bookkeeping, so the
  floor under the other two modes on the same backend. (The mujoco C baseline starts from ``qpos0`` with
  zero control, where the arm falls: its contacts are not the task's.)
* ``c-policy``: the ``policy`` mode's net and params on the task built with the mujoco C physics backend
  (``tasks.make(..., backend="c")``), run by the loop evaluation runs (``evaluate.make_eval_fn``):
  ``rollout.run_until_done_batch`` over ``rollout.policy_actor`` under ``rollout.batched``, in the chunks
  ``rollout.default_chunk`` gives (one per XLA device). The controller, policy and task hooks are JAX;
  each tick's physics is one call into a ``mujoco.batch.Batch`` per chunk. An episode stops stepping once
  it is done, so the rate counts the steps taken. Its timed call includes the reset and building the
  batches, as an evaluation call does. A task the C backend cannot run is skipped, with the reason on
  stderr (all three tasks run).

``teleop`` and ``policy`` run ``rollout.run_episodes`` for ``--steps`` policy steps, ``c-policy``
``rollout.run_until_done_batch`` up to ``--steps``, and every mode goes through ``rollout.batched`` (the
function evaluation and collection use), so what is measured is what they get. A rollout whose state went
non-finite is counted (``nan_rollouts`` in the JSON) and reported on stderr. Each ``--devices`` value runs in its own process (XLA's host device count is fixed when jax is
imported), with ``WAVEJAX_CPU_DEVICES`` set. ``--plot`` saves the scaling curves (throughput vs batch, one line per device count) if matplotlib is
importable.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
#: XLA_FLAGS as this process found them: ``import wavejax`` adds this process's host device count to them,
#: and each worker must choose its own (``$WAVEJAX_CPU_DEVICES``)
XLA_FLAGS_AT_START = os.environ.get("XLA_FLAGS")

TICKS = 25
#: ``wavejax.policy.ATTENTIONS``, spelled out so that argparse runs before jax is imported (tests/test_policy.py
#: checks they agree)
ATTENTIONS = ("window", "stream")
MODES = ("teleop", "policy", "physics", "c-policy")
#: the modes that run on MJX (``episode_fn``); ``c-policy`` runs on the mujoco C backend
MJX_MODES = ("teleop", "policy", "physics")


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def code_version() -> dict:
    """Which wavejax a run imported (its folder) and, from a git checkout, its commit ("-dirty" with
    uncommitted changes): an A/B against another tree must say which code each side ran."""
    import wavejax

    where = os.path.dirname(os.path.dirname(os.path.abspath(wavejax.__file__)))
    git = lambda *a: subprocess.run(["git", "-C", where, *a], capture_output=True, text=True)  # noqa: E731
    try:
        head = git("rev-parse", "--short", "HEAD")
    except OSError:  # no git on this machine (the device's copy of the tree, say)
        return {"wavejax": where, "commit": None}
    if head.returncode:
        return {"wavejax": where, "commit": None}
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", "wavejax", "benchmarks").stdout.strip()
    return {"wavejax": where, "commit": head.stdout.strip() + ("-dirty" if dirty else "")}


def timed(fn, repeats: int, baseline=None):
    """(wall seconds, CPU seconds, result) of the fastest of ``repeats`` calls of ``fn()``: on a shared
    machine the other load only ever slows a call down, so the fastest is the least disturbed. With a
    ``baseline`` (``() -> steps/s``), it is measured just before each call, and the fourth element lists
    (seconds of the call, the baseline's rate then) for each: a ratio taken at the same moment."""
    best, pairs = None, []
    for _ in range(max(1, repeats)):
        base = baseline() if baseline else None
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        run = (time.perf_counter() - t0, time.process_time() - c0, out)
        best = run if best is None or run[0] < best[0] else best
        if base is not None:
            pairs.append((run[0], base))
    return best + (pairs,)


def interleaved(steps: int, pairs: list) -> dict:
    """The median over ``timed``'s pairs of the loop's rate (``steps`` a call) over the baseline's then."""
    if not pairs:
        return {}
    ratios = sorted(steps / seconds / base for seconds, base in pairs)
    return {"ratio_interleaved": statistics.median(ratios), "ratios_interleaved": ratios}


def bench_mujoco_c(task_name: str, batch: int, nstep: int, physics: dict | None = None,
                   repeats: int = 1) -> tuple[float, float]:
    """(physics steps per wall second, per CPU second) of mujoco C stepping the task's model from its keyframe-free initial state, zero
    control, on ``os.cpu_count()`` threads."""
    import mujoco
    import numpy as np
    from mujoco import rollout as mj_rollout

    from wavejax.tasks import mj_model as task_model

    mj_model = task_model(task_name, physics)
    nthread = os.cpu_count() or 1
    data = [mujoco.MjData(mj_model) for _ in range(nthread)]
    kind = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros((batch, mujoco.mj_stateSize(mj_model, kind)))
    mujoco.mj_forward(mj_model, data[0])
    mujoco.mj_getState(mj_model, data[0], state0[0], kind)
    state0[:] = state0[0]
    ctrl = np.zeros((batch, nstep, mj_model.nu))
    with mj_rollout.Rollout(nthread=nthread) as r:
        r.rollout(mj_model, data, state0, ctrl)  # warm up
        dt, cpu, _, _ = timed(lambda: r.rollout(mj_model, data, state0, ctrl), repeats)
    return batch * nstep / dt, batch * nstep / cpu


def bench_robosuite(task_name: str, python: str, steps: int) -> dict | None:
    """The robosuite baseline row of a task (``benchmarks/robosuite_baseline.py``, run by ``python``), or
    None, with the reason on stderr, where that interpreter has no robosuite or it fails."""
    script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "robosuite_baseline.py")
    p = subprocess.run([python, script, task_name, "--steps", str(steps)], capture_output=True, text=True)
    if p.returncode:
        why = "not installed" if p.returncode == 3 else "failed: " + (p.stderr.strip().splitlines() or ["?"])[-1]
        print(f"# {task_name}: robosuite {why} ({python}); no robosuite row", file=sys.stderr)
        return None
    r = json.loads(p.stdout.strip().splitlines()[-1])
    rate = r["physics_steps_per_s"]
    return {"task": task_name, "mode": "physics", "backend": f"robosuite {r['robosuite']} {r['env']} OSC_POSE, 1 env",
            "device": "cpu", "batch": 1, "devices": 1, "shards": 1, "physics_steps_per_s": rate,
            "env_steps_per_s": rate / TICKS, "compile_s": 0.0, "physics_steps_per_cpu_s": r["physics_steps_per_cpu_s"],
            "robosuite": r}


def untrained_policy(task, policy_size: str = "cpu", attention: str = "window"):
    """(config, params) of the freshly initialised policy the ``policy`` mode runs: the task's default
    observations, ``policy_size`` one of ``tasks.SIZES`` (``"cpu"``, or ``"paper"``: the task's own), and
    ``attention`` one of ``policy.ATTENTIONS``."""
    import jax

    from wavejax import policy, tasks

    keys = policy.obs_keys_for(task, task.arch.name)
    pcfg = policy.PolicyConfig(arch=task.arch.name, obs_keys=keys, dropout=0.0, attention=attention,
                               action_dim=7 if task.has_gripper else 6,
                               **tasks.model_size(task.name, policy_size))
    obs = jax.eval_shape(task.reset, task.default_params(), jax.random.key(0)).obs
    return pcfg, policy.init(pcfg, jax.random.key(1), sum(obs[k].shape[-1] for k in keys))


def episode_fn(task, mode: str, steps: int, policy_size: str = "cpu", attention: str = "window"):
    """``(keys (B,), sims (B,)) -> final qpos (B, nq)`` running ``steps`` policy steps of ``mode`` (one of
    :data:`MJX_MODES`) over a chunk: the ``fn`` of ``rollout.batched(..., per_chunk=True)``. ``task`` is
    built with the MJX backend."""
    import jax

    from wavejax import rollout, tasks

    if task.backend != "mjx":
        raise ValueError(f"mode {mode!r} runs on MJX; the task's backend is {task.backend!r}")
    p = task.default_params()
    if mode == "teleop":
        actor = rollout.teleop_actor(task, p, tasks.operator(task.name))
        actor_input = rollout.empty_script(steps)
    elif mode == "policy":
        pcfg, actor_input = untrained_policy(task, policy_size, attention)
        actor = rollout.policy_actor(task, p, pcfg)
    elif mode == "physics":
        from mujoco import mjx

        arm_ctrl, arm_dof = task.robot.arm_ctrl, task.robot.arm_dof

        def episode(key):
            ts = task.reset(p, key)
            m = task.spec.episode_model(task.model, ts.episode)
            d = ts.data.replace(ctrl=ts.data.ctrl.at[arm_ctrl].set(ts.data.qfrc_bias[arm_dof]))

            def tick(d, _):
                return mjx.step(m, d), None

            d, _ = jax.lax.scan(tick, d, None, length=steps * TICKS)
            return d.qpos  # bench_wavejax counts the non-finite rows

        return lambda keys, sims: jax.vmap(episode)(keys)
    else:
        raise ValueError(f"mode = {mode!r}; allowed: {MJX_MODES}")

    def episodes(keys, sims):
        ts, _ = rollout.run_episodes(task, lambda _: (p, actor, actor_input), keys, horizon=steps, sims=sims)
        return ts.data.qpos

    return episodes


def bench_wavejax(task, mode: str, batch: int, steps: int, chunk: int, policy_size: str = "cpu",
                  attention: str = "window", repeats: int = 1, baseline=None):
    import jax
    import numpy as np

    from wavejax import rollout

    episode = episode_fn(task, mode, steps, policy_size, attention)
    chunk = max(c for c in range(1, min(chunk, batch) + 1) if batch % c == 0)  # widest that divides
    keys = jax.random.split(jax.random.key(0), batch)
    fn = jax.jit(lambda k: rollout.batched(episode, k, chunk, per_chunk=True, backend=task.backend))
    t0 = time.perf_counter()
    jax.block_until_ready(fn(keys))
    first = time.perf_counter() - t0
    run_s, cpu_s, qpos, pairs = timed(lambda: jax.block_until_ready(fn(keys)), repeats, baseline)
    assert fn._cache_size() == 1, "recompiled on a repeated call"
    nan = int(np.sum(~np.all(np.isfinite(np.asarray(qpos)), axis=-1)))
    if nan:
        print(f"# {task.name} {mode} batch {batch}: {nan} of {batch} rollouts went non-finite", file=sys.stderr)
    shards = rollout.shard_count(batch // chunk, chunk, backend=task.backend)
    rate = batch * steps * TICKS / run_s
    return {"physics_steps_per_s": rate, "env_steps_per_s": rate / TICKS, "compile_s": first - run_s,
            "run_s": run_s, "cpu_s": cpu_s,
            "physics_steps_per_cpu_s": batch * steps * TICKS / cpu_s, "chunk": chunk, "shards": shards,
            "nan_rollouts": nan, **interleaved(batch * steps * TICKS, pairs)}


def bench_c_policy(task, batch: int, steps: int, policy_size: str = "cpu", attention: str = "window",
                   repeats: int = 1, baseline=None):
    """The ``c-policy`` mode: up to ``steps`` policy steps of an untrained policy on ``task`` (built with the
    mujoco C backend), through evaluation's loop: ``rollout.run_until_done_batch`` under
    ``rollout.batched``, chunked by ``rollout.default_chunk``."""
    import jax
    import numpy as np

    from wavejax import rollout

    p = task.default_params()
    pcfg, pparams = untrained_policy(task, policy_size, attention)
    actor = rollout.policy_actor(task, p, pcfg)
    chunk = rollout.default_chunk(task.backend, batch)

    def run(keys, sims, pparams):
        ts = rollout.run_until_done_batch(task, lambda _: (p, actor, pparams), keys, horizon=steps, sims=sims)
        return ts.t, ts.nan

    fn = jax.jit(lambda keys, pparams: rollout.batched(lambda k, sims: run(k, sims, pparams), keys, chunk,
                                                       per_chunk=True, backend=task.backend))
    keys = jax.random.split(jax.random.key(0), batch)
    t0 = time.perf_counter()
    jax.block_until_ready(fn(keys, pparams))
    first = time.perf_counter() - t0
    run_s, cpu_s, (ran_steps, nans), pairs = timed(lambda: jax.block_until_ready(fn(keys, pparams)), repeats,
                                                   baseline)
    assert fn._cache_size() == 1, "recompiled on a repeated call"
    nan = int(np.sum(np.asarray(nans)))
    if nan:
        print(f"# {task.name} c-policy batch {batch}: {nan} of {batch} rollouts went unstable", file=sys.stderr)
    ran = int(np.sum(np.asarray(ran_steps)))  # episodes that ended early (a success) stop stepping
    rate = ran * TICKS / run_s
    return {"physics_steps_per_s": rate, "env_steps_per_s": rate / TICKS, "compile_s": first - run_s,
            "run_s": run_s, "cpu_s": cpu_s, "physics_steps_per_cpu_s": ran * TICKS / cpu_s, "chunk": chunk,
            "shards": rollout.shard_count(batch // chunk, chunk, backend=task.backend), "nan_rollouts": nan,
            **interleaved(ran * TICKS, pairs)}


def worker(args) -> list[dict]:
    """Runs in a process whose XLA device count was fixed by ``$WAVEJAX_CPU_DEVICES``."""
    import wavejax  # XLA flags first (wavejax.env), then jax

    if args.cache:
        wavejax.env.enable_cache()
    import jax

    from wavejax import tasks
    from wavejax.tasks import base

    if args.precision == "default":  # the platform's matmul default (TF32 on a recent GPU) for the physics
        base.PRECISION = None
    physics = tasks.parse_physics(args.physics)
    rows = []
    for name in args.tasks:
        made = {}  # backend -> the task built on it
        for mode in args.modes:
            backend = "c" if mode == "c-policy" else "mjx"
            if backend not in made:
                try:
                    made[backend] = tasks.make(name, arch=args.arch, physics=physics, backend=backend)
                except NotImplementedError as e:  # the C backend cannot read what the task needs
                    print(f"# {name}: {mode} skipped: {e}", file=sys.stderr)
                    made[backend] = None
            task = made[backend]
            if task is None:
                continue
            native = (lambda: bench_mujoco_c(name, 64, 500, physics)[0]) if args.interleave else None
            for batch in args.batches:
                if mode == "c-policy":
                    r = bench_c_policy(task, batch, args.steps, args.policy_size, args.attention, args.repeats,
                                       native)
                else:
                    r = bench_wavejax(task, mode, batch, args.steps, args.chunk, args.policy_size, args.attention,
                                      args.repeats, native)
                net = args.policy_size + ("" if args.attention == "window" else f" {args.attention}")
                r.update(task=name, mode=mode, batch=batch, policy_size=args.policy_size, attention=args.attention,
                         precision=args.precision,
                         backend={"physics": "mjx physics only", "c-policy": "mujoco C + jax policy"}.get(
                             mode, f"mjx {mode}") + (f" ({net} net)" if "policy" in mode else ""),
                         devices=jax.local_device_count(), device=f"{jax.devices()[0].platform} x{r['shards']}")
                rows.append(r)
                print(f"# {name} {mode} batch {batch} devices {r['shards']}: "
                      f"{r['physics_steps_per_s']:,.0f} physics steps/s", file=sys.stderr, flush=True)
    return rows


def run_workers(args) -> list[dict]:
    rows = []
    for n in args.devices:
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "rows.json")
            cmd = [sys.executable, os.path.abspath(__file__), "--worker", out, "--tasks", *args.tasks,
                   "--batches", *map(str, args.batches), "--modes", *args.modes, "--steps", str(args.steps),
                   "--chunk", str(args.chunk), "--arch", args.arch, "--policy-size", args.policy_size,
                   "--attention", args.attention, "--precision", args.precision, "--repeats", str(args.repeats),
                   *(["--interleave"] if args.interleave else []),
                   "--physics", *args.physics]
            cmd += ["--cache"] if args.cache else []
            env = dict(os.environ, WAVEJAX_CPU_DEVICES=str(n))
            if XLA_FLAGS_AT_START is None:  # not this process's flags, set by its import of wavejax
                env.pop("XLA_FLAGS", None)
            else:
                env["XLA_FLAGS"] = XLA_FLAGS_AT_START
            subprocess.run(cmd, env=env, check=True)
            with open(out) as f:
                rows += json.load(f)
    return rows


def plot(rows: list[dict], path: str) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    baseline = lambda r: r["backend"].startswith(("mujoco C rollout", "robosuite"))
    curves = sorted({(r["task"], r["mode"]) for r in rows if not baseline(r)})
    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 4), squeeze=False)
    for ax, (task, mode) in zip(axes[0], curves):
        mine = [r for r in rows if r["task"] == task and r.get("mode") == mode and not baseline(r)]
        for shards in sorted({r["shards"] for r in mine}):
            pts = sorted((r["batch"], r["physics_steps_per_s"]) for r in mine if r["shards"] == shards)
            ax.plot(*zip(*pts), marker="o", label=f"{shards} device(s)")
        for b, style in zip((r for r in rows if r["task"] == task and baseline(r)), ("--", ":")):
            ax.axhline(b["physics_steps_per_s"], ls=style, c="k", label=b["backend"])
        ax.set(xscale="log", yscale="log", xlabel="batch", ylabel="physics steps / s", title=f"{task}, {mode}")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return True


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["lift"], help="registry names")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 500])
    ap.add_argument("--devices", type=int, nargs="+", default=[os.cpu_count() or 1],
                    help="XLA host device counts to run (one process each)")
    ap.add_argument("--modes", nargs="+", default=["teleop", "policy"], choices=MODES)
    ap.add_argument("--steps", type=int, default=4, help="policy steps per timed call (x25 ticks)")
    ap.add_argument("--chunk", type=int, default=50,
                    help="vmap width inside rollout.batched, for the MJX modes (c-policy: rollout.default_chunk, "
                         "one chunk per XLA device)")
    ap.add_argument("--arch", default="WA")
    ap.add_argument("--policy-size", default="cpu", choices=["cpu", "paper"],
                    help="policy mode's network: the cpu preset, or the paper's size for the task")
    ap.add_argument("--attention", default="window", choices=ATTENTIONS,
                    help="the policy's attention (wavejax.policy): the paper's window, or the cached stream variant")
    ap.add_argument("--physics", nargs="*", default=[], metavar="KEY=VALUE",
                    help="solver options to override (tasks.PHYSICS_OPTIONS), e.g. iterations=3 ls_iterations=4")
    ap.add_argument("--precision", default="highest", choices=["highest", "default"],
                    help="matmul precision of the physics and controller (wavejax.tasks.base.PRECISION); "
                         "'default' is the platform's (TF32 on a recent GPU), to measure what full float32 costs")
    ap.add_argument("--repeats", type=int, default=1,
                    help="timed calls of each row and of the baseline; the fastest is reported")
    ap.add_argument("--interleave", action="store_true",
                    help="also time the native rollout just before each timed call, in the worker, and report the "
                         "median of the ratios taken at the same moment (ratio_interleaved)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None, help="save the scaling curves here (needs matplotlib)")
    ap.add_argument("--cache", action="store_true",
                    help="use the persistent compilation cache (repeat runs; compile s then is a cache load)")
    ap.add_argument("--robosuite-python", default=sys.executable,
                    help="interpreter that has robosuite, for its baseline row (robosuite 1.5.1 fails with "
                         "mujoco 4: give it a virtual environment of its own); default this one")
    ap.add_argument("--robosuite-steps", type=int, default=200,
                    help="environment steps the robosuite baseline times; 0 skips it")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.worker:
        rows = worker(args)
        with open(args.worker, "w") as f:
            json.dump(rows, f)
        return 0

    from wavejax import tasks
    from wavejax.tasks import REGISTRY

    tasks.parse_physics(args.physics)  # a bad option fails here, before any worker starts
    for name in args.tasks:
        if name not in REGISTRY:
            raise SystemExit(f"--tasks {name!r} is unknown; allowed: {sorted(REGISTRY)}")
    rows = run_workers(args)
    nthread = os.cpu_count() or 1
    baselines = {}
    for name in args.tasks:
        rate, per_cpu = bench_mujoco_c(name, 64, 500, tasks.parse_physics(args.physics), args.repeats)
        baselines[name] = rate
        rows.append({"task": name, "mode": "physics", "backend": f"mujoco C rollout {nthread}t, physics only",
                     "device": "cpu", "batch": 64, "devices": 1, "shards": 1, "physics_steps_per_s": rate,
                     "env_steps_per_s": rate / TICKS, "compile_s": 0.0,
                     "physics_steps_per_cpu_s": per_cpu})
    robosuite = {}
    for name in args.tasks if args.robosuite_steps > 0 else ():
        r = bench_robosuite(name, args.robosuite_python, args.robosuite_steps)
        if r is not None:
            robosuite[name] = r["physics_steps_per_s"]
            rows.append(r)
    for r in rows:
        r["ratio_to_mujoco_c"] = r["physics_steps_per_s"] / baselines[r["task"]]
        if r["task"] in robosuite:
            r["ratio_to_robosuite"] = r["physics_steps_per_s"] / robosuite[r["task"]]

    import mujoco

    machine = {"cpu": cpu_name(), "cores": os.cpu_count(), "mujoco": mujoco.__version__,
               "date": time.strftime("%Y-%m-%d"), "load_avg_1m_at_end": os.getloadavg()[0],
               "steps_per_call": args.steps, "repeats": args.repeats, "interleave": args.interleave,
               "chunk": args.chunk, "arch": args.arch,
               "physics": tasks.parse_physics(args.physics), "code": code_version()}
    print(f"machine: {machine}")

    def rs(r):
        """The "x robosuite" column (the ratio to robosuite's one environment), where it was measured."""
        if not robosuite:
            return ""
        return f" {r['ratio_to_robosuite']:>11.2f}" if "ratio_to_robosuite" in r else f" {'-':>11}"

    print(f"{'task':6} {'backend':42} {'device':8} {'batch':>6} {'phys steps/s':>13} {'env steps/s':>12} "
          f"{'ratio':>7} {'compile s':>9} {'steps/cpu-s':>11}" + (f" {'x robosuite':>11}" if robosuite else "")
          + (f" {'interleaved':>11}" if args.interleave else ""))
    for r in rows:
        print(f"{r['task']:6} {r['backend'][:42]:42} {r['device']:8} {r['batch']:>6} "
              f"{r['physics_steps_per_s']:>13,.0f} {r['env_steps_per_s']:>12,.1f} {r['ratio_to_mujoco_c']:>7.3f} "
              f"{r['compile_s']:>9.1f} {r['physics_steps_per_cpu_s']:>11,.0f}" + rs(r)
              + (f" {r['ratio_interleaved']:>11.3f}" if "ratio_interleaved" in r else ""))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine, "rows": rows}, f, indent=2)
    if args.plot and not plot(rows, args.plot):
        print("matplotlib is not importable; no plot", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
