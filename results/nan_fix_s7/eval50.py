"""Evaluate a checkpoint on the table.py protocol (seeds 2, envs 25, chunk 25); print per-env nan/success."""
import sys, json, time
from wavejax.cli import set_xla_flags
set_xla_flags()
import jax, numpy as np
from wavejax import evaluate, tasks, train
arch, path, out = sys.argv[1], sys.argv[2], sys.argv[3]
task_name = sys.argv[4] if len(sys.argv) > 4 else "wipe"
_, pcfg, params = train.load_policy(path)
task = tasks.make(task_name, arch=arch)
cfg = evaluate.EvalConfig(seeds=2, envs=25, chunk=25)
keys = jax.device_put(evaluate.env_keys(2, 25))
fn = evaluate.make_eval_fn(task, task.default_params(), pcfg, cfg.chunk)
t = time.time()
s, n, st, r = jax.block_until_ready(fn(keys, params))
s, n, st, r = map(np.asarray, (s, n, st, r))
res = dict(success=s.astype(int).tolist(), nan=n.astype(int).tolist(), steps=st.tolist(), reward=r.tolist(),
           n_nan=int(n.sum()), n_success=int(s.sum()), seconds=time.time() - t, devices=jax.local_device_count())
json.dump(res, open(out, "w"))
print("nan envs", np.flatnonzero(n).tolist(), "steps", st[n].tolist(), "successes", int(s.sum()), "nan", int(n.sum()))
