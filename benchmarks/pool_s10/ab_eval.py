"""Time one tree's evaluation of a checkpoint: compile+run, then steady state. argv: seeds chunk [checkpoint]"""
import json, sys
from wavejax.cli import _setup_jax
_setup_jax(cache=False)
import jax
from wavejax import evaluate, tasks, train, rollout
seeds, chunk = int(sys.argv[1]), int(sys.argv[2])
tcfg, pcfg, params = train.load_policy(sys.argv[3] if len(sys.argv) > 3 else "/tmp/ab/ma.ckpt")
task = tasks.make(tcfg.task, arch=tcfg.arch)
cfg = evaluate.EvalConfig(seeds=seeds, envs=50, chunk=chunk)
fn = evaluate.make_eval_fn(task, task.default_params(), pcfg, chunk)
r1 = evaluate.evaluate(task, pcfg, params, cfg, eval_fn=fn)
r2 = evaluate.evaluate(task, pcfg, params, cfg, eval_fn=fn)
out = {"tree": rollout.__file__, "pooled": hasattr(rollout, "pooled"), "seeds": seeds, "chunk": chunk,
       "first_s": r1["seconds"], "steady_s": r2["seconds"], "mean": r2["mean"], "successes": r2["successes"],
       "mean_steps": r2["mean_steps"], "devices": jax.local_device_count(), "cache": fn._cache_size()}
print(json.dumps(out))
