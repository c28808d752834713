"""Evaluate on seeds 2..5 of the protocol (100 more environments), chunk 25."""
import sys, json, time
from wavejax.cli import set_xla_flags
set_xla_flags()
import jax, numpy as np
import wavejax
from wavejax import evaluate, tasks, train
arch, path, out = sys.argv[1], sys.argv[2], sys.argv[3]
print("wavejax from", wavejax.__file__, flush=True)
_, pcfg, params = train.load_policy(path)
task = tasks.make("wipe", arch=arch)
keys = jax.device_put(evaluate.env_keys(6, 25)[50:])
fn = evaluate.make_eval_fn(task, task.default_params(), pcfg, 25)
t = time.time()
s, n, st, r = map(np.asarray, jax.block_until_ready(fn(keys, params)))
json.dump(dict(success=s.astype(int).tolist(), nan=n.astype(int).tolist(), steps=st.tolist(), reward=r.tolist(),
               seconds=time.time() - t), open(out, "w"))
print("nan envs", np.flatnonzero(n).tolist(), "successes", int(s.sum()), "nan", int(n.sum()), "mean reward", float(r[~n].mean()))
