#!/usr/bin/env bash
# The full physical comparison of docs/deploy.md: 3 tasks x N trials x both deployments, with the
# policy's real latency and with 700 ms emulated (the paper's 7B model). By default one trial at a
# time (a 2-core machine is overloaded by two: twin stalls and watchdog trips), SWIM and direct
# alternating per task; PARALLEL=1 runs the two deployments side by side (two twins).
# START=K runs held-out conditions K..K+N-1 into "<cell>-from<K>" directories, so that a comparison
# can be extended (the table adds the runs of one cell up and refuses a condition counted twice).
#   [LATENCIES="0 700"] [START=0] [PARALLEL=1] scripts/run_comparison.sh [N=20] [extra swim-flow trials args...]
set -euo pipefail
cd "$(dirname "$0")/.."
N="${1:-20}"; shift || true
LATENCIES="${LATENCIES:-0 700}"
START="${START:-0}"
SUFFIX=""; [ "$START" = 0 ] || SUFFIX="-from$START"
SF=.venv/bin/swim-flow
export MUJOCO_GL=egl
mkdir -p runs/trials
one() {  # deployment task latency
    "$SF" trials --dataflow "dataflows/$1.yaml" --task "$2" --n "$N" --extra-latency-ms "$3" \
        --start "$START" --out "runs/trials/$1-$2-${3}ms$SUFFIX" --no-progress "${@:4}" \
        > "runs/trials/$1-$2-${3}ms$SUFFIX.out" 2>&1 || echo "[compare] $1 $2 ${3} ms failed"
}
for lat in $LATENCIES; do
    for task in packing reaching grasping; do
        if [ -n "${PARALLEL:-}" ]; then
            one swim "$task" "$lat" "$@" & one direct "$task" "$lat" "$@" & wait
        else
            one swim "$task" "$lat" "$@"
            one direct "$task" "$lat" "$@"
        fi
    done
done
"$SF" trials --table $(dirname runs/trials/*/results.jsonl) | tee runs/trials/table.md
