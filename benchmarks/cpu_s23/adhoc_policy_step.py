"""Ad hoc: the cost of one policy step at 500 envs, Lift paper size, window vs stream (CPU)."""
import sys, time
from wavejax.cli import set_xla_flags
set_xla_flags()
import jax, jax.numpy as jnp, numpy as np
from wavejax import policy, cli
B = int(sys.argv[1]) if len(sys.argv) > 1 else 500
O = 30
for att in ("window", "stream"):
    cfg = policy.PolicyConfig(arch="WA", obs_keys=(), attention=att, dropout=0.0, **cli.MODEL_SIZES["lift"])
    p = policy.init(cfg, jax.random.key(0), O)
    mem = policy.memory(cfg)
    st = jax.vmap(lambda _: mem.init(O))(jnp.arange(B))
    obs = jax.random.normal(jax.random.key(1), (B, O))
    step = jax.jit(jax.vmap(lambda s, o: mem.step(p, s, o)), donate_argnums=0)
    a, st = step(st, obs); jax.block_until_ready(a)
    ts = []
    for r in range(5):
        t0 = time.perf_counter(); a, st = step(st, obs); jax.block_until_ready(a); ts.append(time.perf_counter() - t0)
    print(att, f"{1e3*np.median(ts):.1f} ms per policy step at {B}", flush=True)
