"""Evaluate a checkpoint on seeds [FIRST, LAST) x 25 environments of the protocol, chunk 25, as
experiments/table.py evaluates; write per-environment success, NaN, steps and reward to OUT (JSON).

    python results/nan_fix_s7/eval_envs.py ARCH CHECKPOINT OUT [TASK] [FIRST LAST]

The rows of README.md: seeds 0-2 (the 50 environments of the CPU table runs) and, for Wipe MA, seeds 2-6.
"""
import json
import sys
import time

from wavejax.cli import set_xla_flags

set_xla_flags()
import jax  # noqa: E402
import numpy as np  # noqa: E402

from wavejax import evaluate, tasks, train  # noqa: E402

ENVS = 25
arch, path, out = sys.argv[1:4]
task_name = sys.argv[4] if len(sys.argv) > 4 else "wipe"
first, last = (int(sys.argv[5]), int(sys.argv[6])) if len(sys.argv) > 6 else (0, 2)
_, pcfg, params = train.load_policy(path)
task = tasks.make(task_name, arch=arch)
keys = jax.device_put(evaluate.env_keys(last, ENVS)[first * ENVS:])
fn = evaluate.make_eval_fn(task, task.default_params(), pcfg, ENVS)
t = time.time()
s, n, st, r = map(np.asarray, jax.block_until_ready(fn(keys, params)))
json.dump(dict(success=s.astype(int).tolist(), nan=n.astype(int).tolist(), steps=st.tolist(), reward=r.tolist(),
               n_nan=int(n.sum()), n_success=int(s.sum()), seconds=time.time() - t,
               devices=jax.local_device_count()), open(out, "w"))
print("nan envs", np.flatnonzero(n).tolist(), "steps", st[n].tolist(), "successes", int(s.sum()), "nan", int(n.sum()),
      "mean reward", float(r[~n].mean()))
