"""Where the device time goes: a kernel-level profile of one jitted call, read from JAX's own profiler.

    python benchmarks/kernels.py train [--size wipe] [--batch 300] [--dtype float32] [--dropout 0.1]
    python benchmarks/kernels.py loop  [--task lift] [--mode policy] [--batch 16384] [--steps 4]
                                       [--policy-size cpu] [--chunk N]
                                       [--physics iterations=3 ...]
    ... [--reps 5] [--top 25 (0: every op)] [--json out.json] [--hlo optimised.hlo.txt]

``train`` profiles ``bench_train``'s train step (forward over windows, loss, backward, clipping, AdamW);
``loop`` profiles ``run.py``'s batched episode on MJX (``--steps`` policy steps of 25 fused physics ticks;
for the C backend's loop, ``c_tick.py --profile``).

The call is compiled and run once (on a GPU with XLA's command buffers off, unless ``--command-buffers``:
inside a CUDA graph a kernel carries the graph's name, not its own op's), then ``--reps`` calls are traced
with ``jax.profiler.trace``. The trace is read back with ``jax.profiler.ProfileData`` (no TensorBoard
needed), and every op's device time (GPU kernels; on CPU, the XLA ops on the host threads, which may run
two at a time, so their sum can exceed the wall time) is attributed through the optimised HLO to:

* its **kind**: matmul (cuBLAS/cuBLASLt/CUTLASS/Triton GEMM kernels, or HLO ``dot``/``custom-call`` to a
  GEMM), fusion (elementwise and reductions fused by XLA), copy/transpose, RNG, other;
* its **phase and scope**: forward, backward (``transpose(jvp(...))`` in the op's metadata) or
  optimiser, and the innermost ``jax.named_scope`` that ``wavejax.nn`` and ``wavejax.optim`` set
  (attention, mlp, layer_norm, dropout, adamw, ...).

Prints the time per call by kind, by phase and scope, and the top ops; ``--json`` keeps all of it, with
the split of every phase and scope by kind. ``--hlo`` writes the optimised HLO, to read a fusion's body.
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import re
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

#: named scopes that wavejax sets, innermost first when several appear in one op's name.
SCOPES = ("dropout", "layer_norm", "attention", "mlp", "encoder", "head", "adamw",  # wavejax.nn, policy, optim
          "task_inertia", "controller", "task_update", "policy",                    # wavejax's loop
          "fwd_position", "fwd_velocity", "fwd_actuation", "fwd_acceleration", "solve", "euler")  # mjx's stages
GEMM_KERNEL = re.compile(r"gemm|cutlass|cublas|nvjet|xmma|matmul", re.I)
#: ops printed at most (``--json`` keeps all that ``--top`` asks for).
PRINTED_OPS = 60
#: HLO ops whose events contain their bodies' events (on the CPU's host threads).
CONTAINERS = ("while", "conditional", "call")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*[^=]*?\b([a-z][\w\-]*)\(")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_CUSTOM_TARGET = re.compile(r'custom_call_target="([^"]*)"')


def hlo_index(hlo_text: str) -> dict:
    """``instruction name -> (opcode, op_name metadata, custom-call target)`` over the optimised HLO.

    A fusion's own metadata is often empty; it then takes the op_name of the first fused instruction that
    has one (the computations of fusions are printed before their callers, so this is a second pass).
    """
    info, computations, current = {}, {}, None
    for line in hlo_text.splitlines():
        line = re.sub(r"/\*.*?\*/", "", line)  # tuple shapes carry /*index=N*/ comments
        if line and not line.startswith(" ") and "{" in line and "=" not in line.split("{")[0]:
            current = line.split()[0].lstrip("%") if not line.startswith("ENTRY") else line.split()[1].lstrip("%")
            computations[current] = []
            continue
        m = _INSTR.match(line)
        if not m:
            continue
        name, opcode = m.group(1), m.group(2)
        op_name = _OP_NAME.search(line)
        target = _CUSTOM_TARGET.search(line)
        calls = re.search(r"calls=%?([\w.\-]+)", line)
        info[name] = {"opcode": opcode, "op_name": op_name.group(1) if op_name else "",
                      "target": target.group(1) if target else "", "calls": calls.group(1) if calls else ""}
        if current is not None:
            computations[current].append(name)
    for name, rec in info.items():
        if rec["calls"] and rec["calls"] in computations:
            inner = [info[i] for i in computations[rec["calls"]] if i in info]
            if not rec["op_name"]:
                rec["op_name"] = next((i["op_name"] for i in inner if i["op_name"]), "")
            if any(i["opcode"] in ("dot", "convolution") for i in inner):
                rec["has_dot"] = True
    return info


def kind_of(event_name: str, rec: dict | None) -> str:
    rec = rec or {}
    opcode, target = rec.get("opcode", ""), rec.get("target", "")
    if opcode in ("dot", "convolution") or GEMM_KERNEL.search(event_name) or "gemm" in target.lower() \
            or "matmul" in target.lower() or rec.get("has_dot"):
        return "matmul"
    if opcode in ("rng", "rng-bit-generator") or "threefry" in event_name.lower() or "threefry" in target.lower():
        return "rng"
    if opcode in ("copy", "transpose") or event_name.startswith(("copy", "transpose")):
        return "copy/transpose"
    if opcode == "fusion" or "fusion" in event_name:
        return "fusion"
    return "other"


def phase_and_scope(op_name: str) -> tuple[str, str]:
    if "adamw" in op_name:
        phase = "optimiser"
    elif "transpose(" in op_name:
        phase = "backward"
    else:
        phase = "forward"
    parts = [p for p in re.split(r"[/()]", op_name) if p]
    scope = next((p for p in reversed(parts) if p in SCOPES), "-")
    return phase, scope


def device_events(xplane_path: str):
    """(name, hlo_op, duration_ns) of every device op: GPU planes if any, else the host's XLA ops."""
    from jax.profiler import ProfileData

    pd = ProfileData.from_file(xplane_path)
    planes = list(pd.planes)
    gpu = [p for p in planes if p.name.startswith("/device:")]
    out = []
    for plane in gpu or [p for p in planes if p.name == "/host:CPU"]:
        lines = list(plane.lines)
        if gpu:  # the kernels are on the stream lines; others ("XLA Ops", "Steps") repeat their time
            lines = [l for l in lines if l.name.startswith("Stream")] or lines
        for line in lines:
            for ev in line.events:
                hlo_op = {k: v for k, v in ev.stats}.get("hlo_op")
                if not gpu and hlo_op is None:
                    continue  # host threads also carry Python and runtime events
                out.append((ev.name, hlo_op or "", float(ev.duration_ns)))
    return out, bool(gpu)


def profile(fn, args: tuple, reps: int, top: int, hlo_path: str | None = None) -> dict:
    """Compile and run ``fn(*args)`` (a jitted function) once, trace ``reps`` more calls, attribute
    (``top`` ops kept, all of them if 0)."""
    import jax

    hlo = fn.lower(*args).compile().as_text()
    if hlo_path:
        with open(hlo_path, "w") as f:
            f.write(hlo)
    index = hlo_index(hlo)
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    wall = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            for _ in range(reps):
                jax.block_until_ready(fn(*args))
        path = glob.glob(os.path.join(d, "**", "*.xplane.pb"), recursive=True)[0]
        events, on_gpu = device_events(path)
    by_kind, by_scope, by_scope_kind, by_op = (collections.defaultdict(float) for _ in range(4))
    unmatched = 0.0
    for name, hlo_op, ns in events:
        rec = index.get(hlo_op) or index.get(name)
        if rec and rec["opcode"] in CONTAINERS:
            continue  # a host-side loop or call: its body's ops are events of their own
        if rec is None:
            unmatched += ns
        ms = ns / 1e6 / reps
        by_kind[kind_of(name, rec)] += ms
        phase, scope = phase_and_scope(rec["op_name"] if rec else "")
        by_scope[(phase, scope)] += ms
        by_scope_kind[(phase, scope, kind_of(name, rec))] += ms
        by_op[(hlo_op or name, kind_of(name, rec), (rec or {}).get("op_name", ""))] += ms
    total = sum(by_kind.values())
    return {
        "device": str(jax.devices()[0].device_kind), "on_gpu": on_gpu, "reps": reps,
        "wall_ms_per_call": 1e3 * wall, "first_call_s": first, "device_ms_per_call": total,
        "unattributed_ms_per_call": unmatched / 1e6 / reps,
        "by_kind": dict(sorted(by_kind.items(), key=lambda kv: -kv[1])),
        "by_scope": [{"phase": p, "scope": s, "ms": v}
                     for (p, s), v in sorted(by_scope.items(), key=lambda kv: -kv[1])],
        "by_scope_kind": [{"phase": p, "scope": s, "kind": k, "ms": v}
                          for (p, s, k), v in sorted(by_scope_kind.items(), key=lambda kv: -kv[1])],
        "top_ops": [{"op": o, "kind": k, "op_name": n, "ms": v}
                    for (o, k, n), v in sorted(by_op.items(), key=lambda kv: -kv[1])[:top or None]],
    }


def print_report(title: str, r: dict) -> None:
    total = r["device_ms_per_call"] or 1.0
    print(f"\n{title}\ndevice {r['device']} ({'GPU kernels' if r['on_gpu'] else 'host XLA ops'}); "
          f"wall {r['wall_ms_per_call']:.2f} ms a call, device time {r['device_ms_per_call']:.2f} ms a call "
          f"(over {r['reps']} traced calls; {r['unattributed_ms_per_call']:.2f} ms not matched to HLO)")
    print(f"{'kind':16} {'ms':>9} {'share':>6}")
    for k, v in r["by_kind"].items():
        print(f"{k:16} {v:>9.3f} {v / total:>6.1%}")
    print(f"\n{'phase':10} {'scope':12} {'ms':>9} {'share':>6}")
    for row in r["by_scope"]:
        print(f"{row['phase']:10} {row['scope']:12} {row['ms']:>9.3f} {row['ms'] / total:>6.1%}")
    print(f"\n{'top op':34} {'kind':14} {'ms':>8}  op_name (tail)")
    for row in r["top_ops"][:PRINTED_OPS]:
        print(f"{row['op'][:34]:34} {row['kind']:14} {row['ms']:>8.3f}  {row['op_name'][-90:]}")
    if len(r["top_ops"]) > PRINTED_OPS:
        print(f"... {len(r['top_ops']) - PRINTED_OPS} more ops in --json")


def train_target(args):
    import bench_train
    import jax

    step, state = bench_train.make_step(bench_train.size_fields(args.size), args.batch, args.obs_dim,
                                        args.action_dim, args.dropout, args.dtype)
    return step, (*state, jax.random.key(2))


def loop_target(args):
    import jax
    import run as run_bench

    from wavejax import rollout, tasks

    task = tasks.make(args.task, arch=args.arch, physics=tasks.parse_physics(args.physics), backend="mjx")
    episode = run_bench.episode_fn(task, args.mode, args.steps, args.policy_size)
    keys = jax.random.split(jax.random.key(0), args.batch)
    return jax.jit(lambda k: rollout.batched(episode, k, args.chunk or args.batch, per_chunk=True,
                                             backend=task.backend)), (keys,)


def main(argv=None):
    import bench_train  # benchmarks/bench_train.py: stdlib only at import
    import run as run_bench  # benchmarks/run.py: stdlib only at import

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("target", choices=("train", "loop"))
    ap.add_argument("--size", default="wipe", choices=bench_train.SIZES,
                    help="train: policy size (cpu, or a task's size in the paper)")
    ap.add_argument("--batch", type=int, default=None, help="train: windows (300); loop: environments (16384)")
    ap.add_argument("--obs-dim", type=int, default=40)
    ap.add_argument("--action-dim", type=int, default=7)
    ap.add_argument("--dropout", type=float, default=0.1)
    ap.add_argument("--dtype", default="float32", help="train: the policy's compute dtype")
    ap.add_argument("--task", default="lift")
    ap.add_argument("--arch", default="WA")
    ap.add_argument("--mode", default="policy", choices=run_bench.MJX_MODES)
    ap.add_argument("--steps", type=int, default=4, help="loop: policy steps per call")
    ap.add_argument("--policy-size", default="cpu", choices=("cpu", "paper"))
    ap.add_argument("--chunk", type=int, default=None, help="loop: environments per vmap (all of them)")
    ap.add_argument("--physics", nargs="*", default=[], metavar="KEY=VALUE", help="loop: solver options")
    ap.add_argument("--command-buffers", action="store_true",
                    help="keep XLA's CUDA graphs on (faster, but kernels are then attributed to the graph)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--top", type=int, default=25, help="ops to list (0: all)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--hlo", default=None, help="write the optimised HLO text here")
    args = ap.parse_args(argv)
    # before wavejax is imported: it sets XLA's flags, the host device count among them (wavejax.env)
    os.environ.setdefault("WAVEJAX_CPU_DEVICES", "1")
    if not args.command_buffers:
        # CUDA graphs hide the kernels' own HLO names behind the graph's; off, each kernel is attributed.
        os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_gpu_enable_command_buffer="
    import wavejax  # sets XLA's flags (wavejax.env), before jax is imported
    if args.target == "train":
        args.batch = args.batch or 300
        fn, fargs = train_target(args)
        title = f"train step, size {args.size}, batch {args.batch}, dtype {args.dtype}, dropout {args.dropout}"
    else:
        args.batch = args.batch or 16384
        fn, fargs = loop_target(args)
        title = (f"{args.task} {args.mode} loop, batch {args.batch}, {args.steps} policy steps "
                 f"({25 * args.steps} physics ticks) a call, policy size {args.policy_size}")
    r = profile(fn, fargs, args.reps, args.top, args.hlo)
    r["config"] = vars(args)
    r["code"] = run_bench.code_version() | {"version": wavejax.__version__}
    print_report(title, r)
    print(f"code: {r['code']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
