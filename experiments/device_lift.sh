#!/usr/bin/env bash
# Paper-size Lift table (SPEC §5-§7) on one GPU machine reached through the device tool.
#
#   bash experiments/device_lift.sh            # env: DATA, OSC_DATA, ARCHS, EPOCHS, BUDGET (training s), OUT, SITE
#
# WA_OSC trains on its own demonstrations (teleoperated through the OSC slave): OSC_DATA, or collected here.
#
# The mujoco wheels come in .whl/ (see README, "GPU"). One process per architecture, all sharing one
# dataset, so that their XLA compilations use the host's cores at the same time. Checkpoints stay in /tmp
# (tens of MB each); results, logs and the combined table go to $OUT.
set -euo pipefail
SITE=${SITE:-/tmp/site}
DATA=${DATA:-runs/lift200}
ARCHS=${ARCHS:-"MA WA WA_OSC WA_INT"}
EPOCHS=${EPOCHS:-300}
BUDGET=${BUDGET:-280}
OUT=${OUT:-runs/device}
mkdir -p "$OUT"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" .whl/*.whl
export PYTHONPATH="$SITE:$PWD"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt" || true
parts=()
for a in $ARCHS; do
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 python3 experiments/lift_table.py --dataset "$DATA" --out "/tmp/lift_$a" \
      --archs "$a" --epochs "$EPOCHS" --max-train-seconds "$BUDGET" ${OSC_DATA:+--osc-dataset "$OSC_DATA"} \
      > "$OUT/lift_$a.log" 2>&1 &
  parts+=("/tmp/lift_$a")
done
wait || true
for p in "${parts[@]}"; do
  a=${p#/tmp/lift_}; mkdir -p "$OUT/lift_$a"; cp "$p"/results.* "$OUT/lift_$a/" 2>/dev/null || true
done
python3 experiments/lift_table.py --combine $(ls -d "$OUT"/lift_*/ 2>/dev/null) --out "$OUT/lift_table" || true
