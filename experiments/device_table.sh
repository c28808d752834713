#!/usr/bin/env bash
# One row of the paper's tables (its Tables I-III) at the paper's model size, on one GPU machine reached through
# the device tool. Results, logs and the combined table go to $OUT (by default results/paper/<task>_<demos>/device/,
# the raw output from which that row's result.json is written).
#
#   TASK=lift DATA=runs/lift200 OSC_DATA=runs/lift200_osc bash experiments/device_table.sh
#   TASK=door DEMOS=500 bash experiments/device_table.sh     # collects both datasets here first
#
# env: TASK (lift), DEMOS (the paper's), DATA / OSC_DATA (datasets to use; collected here when missing),
#      ARCHS ("MA WA WA_OSC"; WA_INT is always evaluated from WA's training, which is the same computation),
#      EPOCHS (300), BUDGET (training seconds per architecture), EVAL_EVERY (3), SIZE (paper: the task's; or cpu),
#      TRAIN_SET (more TrainConfig overrides, "FIELD=VALUE ..."), MEM_FRACTION (0.2: of the card's memory, per
#      process), COLLECT_BATCH (512; episodes per collection call: a 512-wide Door collection did not finish
#      one batch in 585 s on an H100), OUT, SITE.
#
# The mujoco wheels come in .whl/ (README, "GPU"). One process per trained architecture, sharing the card,
# so that their XLA compilations use the host's cores at the same time; WA_INT's process waits for WA's
# training and evaluates its best checkpoint under WA_INT's execution (interpolated waves). The impedance
# dataset is collected first if missing (MA and WA share it); WA_OSC's process collects its own.
# Everything small (logs, manifests, results) is packed into $OUT/bundle.tgz every 20 s and at the end, so
# a run cut short still brings back what it had (the device returns a handful of files).
set -euo pipefail
SITE=${SITE:-/tmp/site}
TASK=${TASK:-lift}
ARCHS=${ARCHS:-"MA WA WA_OSC"}
EPOCHS=${EPOCHS:-300}
BUDGET=${BUDGET:-200}
EVAL_EVERY=${EVAL_EVERY:-3}
COLLECT_BATCH=${COLLECT_BATCH:-512}
WORK=/tmp/table_$TASK
mkdir -p "$WORK"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" .whl/*.whl
export PYTHONPATH="$SITE:$PWD" PYTHONUNBUFFERED=1
# The paper's count for the task, from table.py (last line: mujoco-mjx prints notices on stdout).
DEMOS=${DEMOS:-$(cd experiments && python3 -c "from table import DEFAULT_DEMOS; print(DEFAULT_DEMOS['$TASK'])" | tail -n 1)}
OUT=${OUT:-results/paper/${TASK}_$DEMOS/device}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt" || true
demos="--demos $DEMOS"
LOGS=$WORK/logs; mkdir -p "$LOGS"
pack() { tar czf "$OUT/.bundle.tgz" -C "$WORK" --exclude='*.ckpt' --exclude='demos.npz' . 2>/dev/null \
           && mv "$OUT/.bundle.tgz" "$OUT/bundle.tgz"; }
( while sleep 20; do pack; done ) & packer=$!
DATA=${DATA:-$WORK/data}
OSC_DATA=${OSC_DATA:-$WORK/data_WA_OSC}
if [ ! -f "$DATA/manifest.json" ]; then
  echo "collect start $(date +%s)" >> "$LOGS/times.txt"
  python3 -m wavejax collect "$TASK" --arch WA --demos "$DEMOS" --batch "$COLLECT_BATCH" --chunk "$COLLECT_BATCH" \
      --out "$DATA" > "$LOGS/collect_WA.log" 2>&1
  echo "collect end $(date +%s)" >> "$LOGS/times.txt"
fi
cp "$DATA/manifest.json" "$LOGS/manifest_WA.json"
run() {  # run NAME ARGS...: one experiments/table.py process
  local name=$1; shift
  XLA_PYTHON_CLIENT_MEM_FRACTION=${MEM_FRACTION:-0.2} python3 experiments/table.py --task "$TASK" --out "$WORK/$name" \
      --dataset "$DATA" --osc-dataset "$OSC_DATA" --demo-batch "$COLLECT_BATCH" ${SIZE:+--size $SIZE} $demos "$@" \
      > "$LOGS/table_$name.log" 2>&1
}
for a in $ARCHS; do
  run "$a" --archs "$a" --epochs "$EPOCHS" --max-train-seconds "$BUDGET" --set eval_every="$EVAL_EVERY" \
      $(for kv in ${TRAIN_SET:-}; do echo --set "$kv"; done) &
done
case " $ARCHS " in *" WA "*) run WA_INT --archs WA_INT --from-run "$WORK/WA/WA" & ;; esac
wait $(jobs -p | grep -v "^$packer\$") || true
python3 experiments/table.py --task "$TASK" $demos --combine $(ls -d "$WORK"/*/ | grep -v -e /data -e /logs) \
    --out "$WORK/table" || true
kill "$packer" 2>/dev/null || true
pack
