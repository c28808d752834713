"""Behaviour-cloning train-step throughput and model-FLOPs utilisation, for a policy size.

    python benchmarks/bench_train.py [--size wipe] [--batch 300] [--steps 20] [--dtypes float32 bfloat16]
                                     [--peak-tflops X]
                                     [--torch] [--torch-compile] [--devices 1 2 4 8 [--weak]] [--json out.json]

Times wavejax's train step (policy forward over windows, masked MSE, backward, global-norm clipping and
AdamW: what ``train.make_epoch_fn`` runs per step) on synthetic windows of the size's context, after one
compiling call. The FLOPs are counted analytically from the architecture (matmuls only, dense causal
attention over the full context, backward = 2 x forward), so the same count serves the PyTorch baseline.

``--torch`` adds a PyTorch implementation of the SAME architecture (pre-LN causal transformer, learned
positions, tanh-GELU, the same MLP encoder and head, AdamW with the same decay and clipping), timed the same
way; it runs only if torch is importable. wavejax itself never imports torch.

``--devices N [N ...]`` adds a data-parallel scaling table: for each device count, one jitted epoch of
``--steps`` steps from ``train.make_epoch_fn`` (windows gathered from synthetic demonstrations, split over
N local devices, gradients summed over them: exactly what ``wavejax train --set devices=N`` runs), timed
after a compiling call, as steps/s, windows/s, windows/s per device and the scaling efficiency against
the first count. ``--batch`` is the global batch (strong scaling); ``--weak`` makes it the per-device one.
On CPU, the process gets as many XLA host devices as the largest N (unless ``WAVEJAX_CPU_DEVICES`` is set).

MFU is reported against ``--peak-tflops`` if given, else against a table of known dense peaks for the
device name and the row's compute dtype (``--dtypes``: float32 matmuls against the TF32 tensor-core peak,
bfloat16 ones against the BF16 peak, twice as high; unknown devices report none).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

#: ``--size`` names: ``cpu`` (``tasks.CPU_SIZE``), or a task's name for its size in the paper
#: (``tasks.model_size(task, "paper")``); spelled out so that argparse runs before wavejax and jax are imported
SIZES = ("cpu", "door", "lift", "wipe")
#: dense tensor-core peaks [TFLOP/s] (vendor data sheets, SXM parts), by compute dtype: TF32 for float32
#: matmuls, BF16 for bfloat16 ones.
PEAKS = {"float32": {"H100": 494.7, "H200": 494.7, "A100": 156.0},
         "bfloat16": {"H100": 989.4, "H200": 989.4, "A100": 312.0}}


def model_flops_per_window(layers: int, embed: int, hidden: int, context: int, obs_dim: int,
                           action_dim: int, mlp_ratio: int = 4) -> float:
    """Forward matmul FLOPs for one window of ``context`` steps (2 per multiply-add)."""
    T, D = context, embed
    per_token = 2 * (obs_dim * hidden + hidden * D)                   # encoder MLP
    per_token += layers * (2 * 4 * D * D                                # q, k, v, out projections
                           + 2 * 2 * T * D                              # logits and att @ v, dense causal
                           + 2 * 2 * mlp_ratio * D * D)                 # feed-forward
    per_token += 2 * (D * hidden + hidden * action_dim)                 # head MLP
    return float(T * per_token)


def size_fields(size: str) -> dict:
    """The PolicyConfig size fields of a ``--size`` name (:data:`SIZES`)."""
    from wavejax import tasks

    if size == "cpu":
        return dict(tasks.CPU_SIZE)
    return tasks.model_size(size, "paper")


def peak_for(device_name: str, override: float | None, dtype: str = "float32") -> float | None:
    if override:
        return override
    for name, peak in PEAKS[dtype].items():
        if name in device_name:
            return peak
    return None


def make_step(size: dict, batch: int, obs_dim: int, action_dim: int, dropout: float, dtype: str = "float32"):
    """(jitted ``step(params, opt, key) -> (params, opt, loss)``, (params, opt)) on fixed synthetic windows."""
    # first: importing wavejax sets XLA's flags (wavejax.env), before jax
    from wavejax import optim, policy, train
    import jax
    import jax.numpy as jnp

    pcfg = policy.PolicyConfig(dropout=dropout, action_dim=action_dim, compute_dtype=dtype, **size)
    params = policy.init(pcfg, jax.random.key(0), obs_dim)
    opt = optim.init(params)
    adam = optim.AdamWConfig()
    C = pcfg.context
    k1, k2 = jax.random.split(jax.random.key(1))
    obs = jax.random.normal(k1, (batch, C, obs_dim))
    act = jax.random.normal(k2, (batch, C, action_dim))
    mask = jnp.ones((batch, C), bool).at[: batch // 2, : C // 3].set(False)  # some windows start mid-way

    def loss_fn(p, key):
        keys = jax.random.split(key, batch)
        pred = jax.vmap(lambda o, m, k: policy.apply(pcfg, p, o, m, k, True))(obs, mask, keys)
        return train.masked_mse(pred, policy.normalize_actions(p, act, obs), mask.astype(jnp.float32))

    @jax.jit
    def step(params, opt, key):
        loss, grads = jax.value_and_grad(loss_fn)(params, key)
        params, opt, _ = optim.update(adam, opt, params, grads, 1e-4)
        return params, opt, loss

    return step, (params, opt)


def bench_jax(size: dict, batch: int, steps: int, obs_dim: int, action_dim: int, dropout: float,
              dtype: str = "float32"):
    step, (params, opt) = make_step(size, batch, obs_dim, action_dim, dropout, dtype)  # imports wavejax, then jax
    import jax

    t0 = time.perf_counter()
    params, opt, loss = jax.block_until_ready(step(params, opt, jax.random.key(2)))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(steps):
        params, opt, loss = step(params, opt, jax.random.key(3 + i))
    jax.block_until_ready(loss)
    run_s = time.perf_counter() - t0
    return {"framework": f"jax {jax.__version__}" + ("" if dtype == "float32" else f" {dtype}"),
            "device": str(jax.devices()[0].device_kind), "dtype": dtype,
            "step_s": run_s / steps, "compile_s": compile_s - run_s / steps, "loss": float(loss)}


def bench_data_parallel(size: dict, batch: int, steps: int, obs_dim: int, action_dim: int, dropout: float,
                        devices: int):
    """One epoch of ``steps`` train steps, data-parallel over ``devices`` local devices (global batch
    ``batch``), through ``train.make_epoch_fn`` on synthetic demonstrations."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from wavejax import data, optim, parallel, policy, train
    from wavejax import config

    pcfg = policy.PolicyConfig(dropout=dropout, action_dim=action_dim, **size)
    tcfg = config.replace(config.TrainConfig(), batch=batch, devices=devices)
    N, T = 64, 2 * pcfg.context  # demonstrations x steps; one window ends at every step
    rng = np.random.default_rng(0)
    steps_n, demos_n = np.meshgrid(np.arange(T), np.arange(N))
    seq = data.Sequences(obs=jnp.asarray(rng.normal(size=(N, T, obs_dim)), jnp.float32),
                         act=jnp.asarray(rng.normal(size=(N, T, action_dim)), jnp.float32),
                         length=jnp.full((N,), T, jnp.int32),
                         index=jnp.asarray(np.stack([demos_n.ravel(), steps_n.ravel()], -1), jnp.int32))
    params = policy.init(pcfg, jax.random.key(0), obs_dim)
    opt = optim.init(params)
    params, opt = parallel.replicate((params, opt), train.data_mesh(tcfg))
    fn = train.make_epoch_fn(pcfg, tcfg, seq, train.epoch_plan(tcfg, pcfg, seq, steps))
    t0 = time.perf_counter()
    params, opt, m = jax.block_until_ready(fn(params, opt, jax.random.key(1)))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    params, opt, m = jax.block_until_ready(fn(params, opt, jax.random.key(2)))
    run_s = time.perf_counter() - t0
    return {"devices": train.data_devices(tcfg), "device": str(jax.devices()[0].device_kind), "batch": batch,
            "step_s": run_s / steps, "compile_s": first - run_s, "loss": float(m["loss"])}


def bench_torch(size: dict, batch: int, steps: int, obs_dim: int, action_dim: int, dropout: float,
                compile_: bool, dtype: str = "float32"):
    """The same policy and train step in PyTorch; None if torch is not importable. ``dtype`` bfloat16
    runs the forward and loss under ``torch.autocast`` (float32 params and optimiser, bf16 matmuls)."""
    try:
        import torch
        from torch import nn
        from torch.nn import functional as F
    except ImportError:
        return None

    dev = "cuda" if torch.cuda.is_available() else "cpu"
    torch.set_float32_matmul_precision("high")  # TF32 tensor cores for float32 matmuls, as XLA uses on GPU
    D, H, L, C, hid = size["embed"], size["heads"], size["layers"], size["context"], size["hidden"]

    class Block(nn.Module):
        def __init__(self):
            super().__init__()
            self.ln1, self.ln2 = nn.LayerNorm(D), nn.LayerNorm(D)
            self.qkv = nn.Linear(D, 3 * D, bias=False)   # wavejax: wq, wk, wv without bias
            self.out = nn.Linear(D, D)                    # wo with bias bo
            self.fc1, self.fc2 = nn.Linear(D, 4 * D), nn.Linear(4 * D, D)
            self.drop = nn.Dropout(dropout)

        def forward(self, x, allowed):  # x (B, T, D), allowed (B, 1, T, T) bool
            B, T, _ = x.shape
            q, k, v = self.qkv(self.ln1(x)).view(B, T, 3, H, D // H).permute(2, 0, 3, 1, 4)
            o = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed,
                                               dropout_p=dropout if self.training else 0.0)
            x = x + self.drop(self.out(o.transpose(1, 2).reshape(B, T, D)))
            return x + self.drop(self.fc2(F.gelu(self.fc1(self.ln2(x)), approximate="tanh")))

    class Policy(nn.Module):
        def __init__(self):
            super().__init__()
            self.enc = nn.Sequential(nn.Linear(obs_dim, hid), nn.GELU(approximate="tanh"), nn.Linear(hid, D))
            self.pos = nn.Parameter(torch.randn(C, D) * 0.02)
            self.blocks = nn.ModuleList(Block() for _ in range(L))
            self.ln_f = nn.LayerNorm(D)
            self.head = nn.Sequential(nn.Linear(D, hid), nn.GELU(approximate="tanh"), nn.Linear(hid, action_dim))

        def forward(self, obs, mask):
            T = obs.shape[1]
            causal = torch.tril(torch.ones(T, T, dtype=torch.bool, device=obs.device))
            allowed = (causal[None] & mask[:, None, :]) | torch.eye(T, dtype=torch.bool, device=obs.device)
            h = self.enc(obs) + self.pos[:T]
            for b in self.blocks:
                h = b(h, allowed[:, None])
            return self.head(self.ln_f(h))

    torch.manual_seed(0)
    model = Policy().to(dev).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=0.01, eps=1e-8)
    obs = torch.randn(batch, C, obs_dim, device=dev)
    act = torch.randn(batch, C, action_dim, device=dev)
    mask = torch.ones(batch, C, dtype=torch.bool, device=dev)
    mask[: batch // 2, : C // 3] = False

    autocast = torch.autocast(dev, dtype=torch.bfloat16, enabled=dtype == "bfloat16")

    def step():
        with autocast:
            pred = model(obs, mask).float()
        m = mask.float()
        loss = ((pred - act).square().sum(-1) * m).sum() / (m.sum().clamp(min=1) * action_dim)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        return loss

    fn = torch.compile(step) if compile_ else step
    sync = torch.cuda.synchronize if dev == "cuda" else (lambda: None)
    t0 = time.perf_counter()
    fn()
    sync()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        loss = fn()
    sync()
    run_s = time.perf_counter() - t0
    name = torch.cuda.get_device_name() if dev == "cuda" else "cpu"
    return {"framework": f"torch {torch.__version__}" + (" compiled" if compile_ else "")
            + ("" if dtype == "float32" else f" {dtype}"), "device": name, "dtype": dtype,
            "step_s": run_s / steps, "compile_s": first - run_s / steps, "loss": float(loss)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="wipe", choices=SIZES,
                    help="cpu (tasks.CPU_SIZE), or a task whose size in the paper to use")
    ap.add_argument("--batch", type=int, default=300)
    ap.add_argument("--steps", type=int, default=20, help="timed steps after the compiling one")
    ap.add_argument("--obs-dim", type=int, default=40, help="observation width (Lift WA: 41)")
    ap.add_argument("--action-dim", type=int, default=7)
    ap.add_argument("--dropout", type=float, default=0.1)
    ap.add_argument("--dtypes", nargs="+", default=["float32"], choices=("float32", "bfloat16"),
                    help="compute dtypes of the matmuls (PolicyConfig.compute_dtype); a row each")
    ap.add_argument("--peak-tflops", type=float, default=None)
    ap.add_argument("--torch", action="store_true", help="also time the PyTorch baseline, if importable")
    ap.add_argument("--torch-compile", action="store_true")
    ap.add_argument("--devices", type=int, nargs="+", default=None, metavar="N",
                    help="also time data-parallel epochs over each of these local device counts")
    ap.add_argument("--weak", action="store_true", help="with --devices: --batch per device, not in all")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.devices:
        # On CPU: enough XLA host devices for the largest count, unless WAVEJAX_CPU_DEVICES says otherwise; set
        # before wavejax is imported, which sets XLA's flags (wavejax.env; ignored on GPU)
        os.environ.setdefault("WAVEJAX_CPU_DEVICES", str(max(args.devices)))

    size = size_fields(args.size)
    flops = 3 * args.batch * model_flops_per_window(size["layers"], size["embed"], size["hidden"],
                                                    size["context"], args.obs_dim, args.action_dim)
    rows = [bench_jax(size, args.batch, args.steps, args.obs_dim, args.action_dim, args.dropout, dtype)
            for dtype in args.dtypes]
    for dtype in args.dtypes if args.torch else ():
        r = bench_torch(size, args.batch, args.steps, args.obs_dim, args.action_dim, args.dropout,
                        args.torch_compile, dtype)
        if r is None:
            print("torch is not importable; no PyTorch baseline", file=sys.stderr)
            break
        rows.append(r)
    print(f"size {args.size} {size}, batch {args.batch}, {flops / 1e9:.1f} GFLOP per train step (model FLOPs)")
    print(f"{'framework':24} {'device':28} {'step ms':>9} {'windows/s':>10} {'TFLOP/s':>8} {'MFU':>6} {'compile s':>9}")
    for r in rows:
        r["windows_per_s"] = args.batch / r["step_s"]
        r["tflops"] = flops / r["step_s"] / 1e12
        peak = peak_for(r["device"], args.peak_tflops, r["dtype"])
        r["mfu"] = r["tflops"] / peak if peak else None
        mfu = f"{r['mfu']:.3f}" if r["mfu"] is not None else "n/a"
        print(f"{r['framework'][:24]:24} {r['device'][:28]:28} {1e3 * r['step_s']:>9.2f} {r['windows_per_s']:>10,.0f} "
              f"{r['tflops']:>8.2f} {mfu:>6} {r['compile_s']:>9.1f}")
    from run import code_version  # benchmarks/run.py: stdlib only at import

    result = {"size": args.size, "batch": args.batch, "flops_per_step": flops, "rows": rows, "code": code_version()}
    print(f"code: {result['code']}")
    if args.devices:
        result["data_parallel"] = dp = []
        for n in args.devices:
            batch = args.batch * n if args.weak else args.batch
            r = bench_data_parallel(size, batch, args.steps, args.obs_dim, args.action_dim, args.dropout, n)
            r["steps_per_s"] = 1.0 / r["step_s"]
            r["windows_per_s"] = batch / r["step_s"]
            r["windows_per_s_per_device"] = r["windows_per_s"] / r["devices"]
            base = dp[0] if dp else r
            r["efficiency"] = r["windows_per_s_per_device"] / base["windows_per_s_per_device"]
            dp.append(r)
        print(f"\ndata-parallel train epochs (train.make_epoch_fn, {args.steps} steps, "
              f"{'weak: batch per device' if args.weak else 'strong: global batch'} {args.batch})")
        print(f"{'devices':>7} {'device':20} {'batch':>6} {'steps/s':>8} {'windows/s':>10} {'per device':>10} "
              f"{'efficiency':>10} {'compile s':>9}")
        for r in dp:
            print(f"{r['devices']:>7} {r['device'][:20]:20} {r['batch']:>6} {r['steps_per_s']:>8.2f} "
                  f"{r['windows_per_s']:>10,.0f} {r['windows_per_s_per_device']:>10,.0f} {r['efficiency']:>10.2f} "
                  f"{r['compile_s']:>9.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
