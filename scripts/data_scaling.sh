#!/usr/bin/env bash
# One point of the data-scaling curve in docs/policy.md: the shipped recipe trained on FACTOR times
# the paper's training conditions (18/32/148 per task, consistent grasps), for the same 20,000 steps
# x batch 4, and evaluated on the shipped checkpoint's held-out draws. Beyond the paper's data budget,
# so never part of the four-method table.
#   scripts/data_scaling.sh FACTOR [BASE_DATASET]
# BASE_DATASET (optional): a dataset of the same recipe with fewer conditions (data/demos_canonical)
# is copied first, so only the new conditions are searched: condition i of a split depends only on
# (task, split, seed, i), and a longer list extends a shorter one, so the result is the same dataset.
# Each step resumes: run it again after an interruption. About 25 min of generation per doubling of the
# grasps, 55-65 min of training and 4 min of evaluation on two cores, run alone.
set -euo pipefail
cd "$(dirname "$0")/.."
FACTOR="${1:?usage: scripts/data_scaling.sh FACTOR [BASE_DATASET]}"
BASE="${2:-}"
case "$FACTOR" in ''|*[!0-9]*|0) echo "FACTOR: a positive integer, got '$FACTOR'" >&2; exit 2;; esac
SF=.venv/bin/swim-flow
export MUJOCO_GL=egl
D="data/demos_scale$FACTOR"
OUT="runs/levers/scale$FACTOR"
if [ -n "$BASE" ]; then
    [ -f "$BASE/manifest.json" ] || { echo "BASE_DATASET: no manifest.json in '$BASE'" >&2; exit 2; }
    if [ -d "$D" ]; then echo "[scaling] $D exists: resuming it (BASE_DATASET not copied)"; else cp -a "$BASE" "$D"; fi
fi
mkdir -p "$OUT"
for task in packing reaching grasping; do
    n=$(( $(.venv/bin/python -c "from spirob.sampling import default_count; print(default_count('$task', 'train'))") * FACTOR ))
    echo "[scaling] $task: $n training conditions"
    "$SF" demos generate --out "$D" --expert grasping=canonical --task "$task" --conditions "$n" --no-progress \
        > "$OUT/generate_$task.log" 2>&1 || { echo "[scaling] generation failed: $OUT/generate_$task.log" >&2; exit 1; }
done
echo "[scaling] training on $D"
OMP_NUM_THREADS=2 MKL_NUM_THREADS=2 "$SF" train --config configs/policy/swim_vla.yaml --data "$D" \
    --out "$OUT" --steps 20000 > "$OUT/train.log" 2>&1 || { echo "[scaling] training failed: $OUT/train.log" >&2; exit 1; }
echo "[scaling] evaluating $OUT/policy"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
E="$SF eval --policy $OUT/policy --no-progress"
( $E --task grasping --seed 0 --out "$OUT/eval_g0" && $E --task grasping --seed 1 --out "$OUT/eval_g1" \
  && $E --task grasping --seed 2 --out "$OUT/eval_g2" ) > "$OUT/eval_a.log" 2>&1 & A=$!
( $E --task packing --task reaching --seed 0 --out "$OUT/eval_pr0" && $E --task reaching --seed 1 --out "$OUT/eval_r1" \
  && $E --task reaching --seed 2 --out "$OUT/eval_r2" \
  && $E --task reaching --task grasping --phrasing heldout --seed 0 --out "$OUT/eval_h0" ) > "$OUT/eval_b.log" 2>&1 & B=$!
wait "$A" || { echo "[scaling] evaluation failed: $OUT/eval_a.log" >&2; exit 1; }
wait "$B" || { echo "[scaling] evaluation failed: $OUT/eval_b.log" >&2; exit 1; }
echo "[scaling] done: $OUT/eval_*/summary.md"
