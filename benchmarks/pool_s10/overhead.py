"""Same steps in both trees: the trained policy for 40 steps (no episode ends that early). argv: seeds chunk [checkpoint]

In the pool's tree, $SEG sets its refill period (policy steps; the default is 4)."""
import json, sys
from wavejax.cli import _setup_jax
_setup_jax(cache=False)
from wavejax import evaluate, tasks, train, rollout
import functools, os
if os.environ.get("SEG"):
    rollout.pooled = functools.partial(rollout.pooled, segment=int(os.environ["SEG"]))
seeds, chunk, H = int(sys.argv[1]), int(sys.argv[2]), 40
tcfg, pcfg, params = train.load_policy(sys.argv[3] if len(sys.argv) > 3 else "/tmp/ab/ma.ckpt")
task = tasks.make(tcfg.task, arch=tcfg.arch)
cfg = evaluate.EvalConfig(seeds=seeds, envs=50, chunk=chunk, horizon=H)
fn = evaluate.make_eval_fn(task, task.default_params(), pcfg, chunk, H)
r1 = evaluate.evaluate(task, pcfg, params, cfg, eval_fn=fn)
ts = []
for _ in range(2):
    ts.append(evaluate.evaluate(task, pcfg, params, cfg, eval_fn=fn)["seconds"])
print(json.dumps({"pooled": hasattr(rollout, "pooled"), "first_s": r1["seconds"], "steady_s": ts,
                  "mean_steps": r1["mean_steps"]}))
