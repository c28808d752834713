#!/usr/bin/env bash
# GPU benchmarks through the device tool (results to $OUT; by default results/benchmarks/gpu_<stage>/raw/, the
# raw output from which that folder's result.json is written). Stages, run as separate calls:
#
#   bash experiments/device_bench.sh loop       # benchmarks/run.py: Lift at batch 1k/4k/16k, Door and Wipe at 4k
#   bash experiments/device_bench.sh train      # benchmarks/bench_train.py, Wipe and Lift sizes, with PyTorch
#   bash experiments/device_bench.sh protocol   # benchmarks/protocol.py: 12 evaluations x 500 rollouts
#                                               # (PROTOCOL_ARGS adds its options, e.g. "--attention stream")
#   bash experiments/device_bench.sh netcost    # benchmarks/run.py at the protocol's batch (500): the loop
#                                               # without a network (teleop) and with the paper-size policy
#   bash experiments/device_bench.sh profile    # benchmarks/kernels.py: where the Wipe-size train step
#                                               # (float32, bfloat16) and the Lift loop spend device time,
#                                               # then bench_train.py in both dtypes next to PyTorch
#   BASE=dir bash experiments/device_bench.sh train_ab   # the Wipe-size train step profiled (every op, and
#                                               # with HLO=1 the optimised HLO) and timed on a base tree and on this
#                                               # one, in one call; make the base with
#                                               #   git archive REV wavejax benchmarks | tar -x -C dir
#   TREES="dir ..." bash experiments/device_bench.sh trees   # the Wipe-size train step timed on each tree
#                                               # ("." this one; PROFILE=1 profiles each too), PyTorch once
#   bash experiments/device_bench.sh lift3m     # benchmarks/run.py: Lift's policy loop at 16k and 64k, with
#                                               # the scene's solver settings and with 4 + 4 iterations
#                                               # (BATCHES, CHUNK and PHYSICS_SETS override them)
#   bash experiments/device_bench.sh stream     # benchmarks/run.py: the paper-size policy loop with the
#                                               # window attention and the cached stream (TASKS, BATCHES)
#   bash experiments/device_bench.sh levers     # the Wipe-size train step: the float32 profile, then
#                                               # bench_train.py as it is (with PyTorch), without dropout,
#                                               # and with cuBLAS for every GEMM
#
# The mujoco wheels come in .whl/ (README, "GPU"). Every stage writes its JSON as it goes. The device tool
# brings back a limited number of files per call (a stage's were once lost to it), so with PACK=1 the
# stage's folder is packed into $OUT.tgz when the script exits, even on failure: run it as
#   OUT=$OUT/<name> PACK=1 bash experiments/device_bench.sh <stage>
set -uo pipefail
SITE=${SITE:-/tmp/site}
OUT=${OUT:-results/benchmarks/gpu_${1:-stage}/raw}
mkdir -p "$OUT"
if [ -n "${PACK:-}" ]; then
  trap 'tar czf "$OUT.tgz" -C "$(dirname "$OUT")" "$(basename "$OUT")" && rm -rf "$OUT"' EXIT
fi
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" .whl/*.whl || exit 1
export PYTHONPATH="$SITE:$PWD" PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader > "$OUT/gpu.txt" 2>&1
case "$1" in
  loop)
    python3 benchmarks/run.py --tasks lift --modes policy teleop --batches 1024 4096 16384 --devices 1 \
        --steps 20 --chunk 16384 --json "$OUT/loop_lift.json" 2>&1 | tee "$OUT/loop_lift.txt"
    python3 benchmarks/run.py --tasks door wipe --modes policy --batches 4096 --devices 1 \
        --steps 20 --chunk 16384 --json "$OUT/loop_door_wipe.json" 2>&1 | tee "$OUT/loop_door_wipe.txt" ;;
  train)
    for size in wipe lift; do
      python3 benchmarks/bench_train.py --size "$size" --batch 300 --steps 20 --torch \
          --json "$OUT/train_$size.json" 2>&1 | tee "$OUT/train_$size.txt"
    done ;;
  netcost)
    for t in ${TASKS:-wipe lift door}; do
      python3 benchmarks/run.py --tasks "$t" --modes teleop policy --policy-size paper --batches 500 --devices 1 \
          --steps 20 --chunk 500 --json "$OUT/netcost_$t.json" 2>&1 | tee "$OUT/netcost_$t.txt"
    done ;;
  profile)
    for dtype in ${DTYPES:-float32 bfloat16}; do
      for p in ${DROPOUTS:-0.1}; do
        python3 benchmarks/kernels.py train --size wipe --batch 300 --dtype "$dtype" --dropout "$p" --reps 3 \
            --json "$OUT/kernels_train_wipe_${dtype}_p$p.json" > "$OUT/kernels_train_wipe_${dtype}_p$p.txt" 2>&1
      done
    done
    [ -n "${NO_BENCH:-}" ] || python3 benchmarks/bench_train.py --size wipe --batch 300 --steps 20 \
        --dtypes float32 bfloat16 --torch --json "$OUT/train_wipe.json" > "$OUT/train_wipe.txt" 2>&1
    python3 benchmarks/kernels.py loop --task lift --batch 16384 --steps 4 --reps 3 \
        --json "$OUT/kernels_loop_lift.json" > "$OUT/kernels_loop_lift.txt" 2>&1 ;;
  train_ab)
    cp benchmarks/kernels.py "${BASE:?BASE=dir holds the base tree}/benchmarks/"
    for tree in "$BASE" .; do
      tag=$([ "$tree" = . ] && echo new || echo base)
      python3 "$tree/benchmarks/kernels.py" train --size wipe --batch 300 --reps 3 --top 0 \
          ${HLO:+--hlo "$OUT/hlo_train_$tag.txt"} --json "$OUT/kernels_train_$tag.json" > "$OUT/kernels_train_$tag.txt" 2>&1
      python3 "$tree/benchmarks/bench_train.py" --size wipe --batch 300 --steps 20 --dtypes ${DTYPES:-float32} \
          $([ "$tree" = . ] && echo ${TORCH:+--torch}) --json "$OUT/train_$tag.json" > "$OUT/train_$tag.txt" 2>&1
    done ;;
  trees)
    # the Wipe-size train step timed on several trees in one call (TREES: folders holding wavejax and
    # benchmarks, "." for this one), with PyTorch after the first; PROFILE=1 adds each tree's profile
    first=1
    for tree in ${TREES:?TREES="dir ..." names the trees}; do
      tag=$([ "$tree" = . ] && echo this || basename "$tree")
      [ -z "${PROFILE:-}" ] || { cp benchmarks/kernels.py "$tree/benchmarks/" 2>/dev/null
        python3 "$tree/benchmarks/kernels.py" train --size wipe --batch 300 --reps 3 --top 0 \
            --json "$OUT/kernels_$tag.json" > "$OUT/kernels_$tag.txt" 2>&1; }
      python3 "$tree/benchmarks/bench_train.py" --size wipe --batch 300 --steps 20 --dtypes ${DTYPES:-float32} \
          $([ -n "$first" ] && echo ${TORCH:+--torch}) --json "$OUT/train_$tag.json" > "$OUT/train_$tag.txt" 2>&1
      first=
    done ;;
  lift3m)
    # the 3M target: Lift's policy loop at the widest batches, the scene's solver and a cheaper one
    # PHYSICS_SETS: one solver setting per line ("" is the scene's); the tag names the file
    while IFS= read -r phys; do
      tag=$(echo "$phys" | sed -e 's/iterations=\([0-9]*\) ls_iterations=\([0-9]*\)/it\1\2/' \
          -e 's/guard_condim=1/guard/' -e 's/ /_/g'); tag=${tag:+_$tag}
      python3 benchmarks/run.py --tasks lift --modes policy --batches ${BATCHES:-16384 65536} --devices 1 \
          --steps 20 --chunk ${CHUNK:-65536} ${phys:+--physics $phys} --json "$OUT/lift3m$tag.json" > "$OUT/lift3m$tag.txt" 2>&1
    done <<< "${PHYSICS_SETS:-$'\niterations=4 ls_iterations=4'}" ;;
  stream)
    for t in ${TASKS:-lift wipe}; do
      for a in window stream; do
        python3 benchmarks/run.py --tasks "$t" --modes policy --policy-size paper --attention "$a" \
            --batches ${BATCHES:-2000} --devices 1 --steps 8 --chunk ${CHUNK:-2000} \
            --json "$OUT/stream_${t}_$a.json" > "$OUT/stream_${t}_$a.txt" 2>&1
      done
    done ;;
  levers)
    python3 benchmarks/kernels.py train --size wipe --batch 300 --dtype float32 --reps 3 --top 40 \
        --json "$OUT/levers_kernels_f32.json" > "$OUT/levers_kernels_f32.txt" 2>&1
    bt="python3 benchmarks/bench_train.py --size wipe --batch 300 --steps 20"
    $bt --dtypes float32 bfloat16 --torch --json "$OUT/levers_base.json" > "$OUT/levers_base.txt" 2>&1
    $bt --dtypes float32 bfloat16 --dropout 0 --torch --json "$OUT/levers_nodrop.json" > "$OUT/levers_nodrop.txt" 2>&1
    XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_triton_gemm=false" $bt --dtypes float32 \
        --json "$OUT/levers_cublas.json" > "$OUT/levers_cublas.txt" 2>&1 ;;
  protocol)
    python3 benchmarks/protocol.py ${PROTOCOL_ARGS:-} --json "$OUT/protocol.json" 2>&1 | tee "$OUT/protocol.txt" ;;
  *) echo "stage = $1; allowed: loop, train, netcost, profile, train_ab, trees, lift3m, stream, levers, protocol" >&2; exit 2 ;;
esac
