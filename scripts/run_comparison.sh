#!/usr/bin/env bash
# The full physical comparison of docs/deploy.md: 3 tasks x N trials x both deployments, with the
# policy's real latency and with 700 ms emulated (the paper's 7B model). SWIM and direct run side by
# side (two twins, two streams), so both see the same machine load.
#   scripts/run_comparison.sh [N=20] [LATENCIES="0 700"] [extra swim-flow trials args...]
set -euo pipefail
cd "$(dirname "$0")/.."
N="${1:-20}"; shift || true
LATENCIES="${LATENCIES:-0 700}"
SF=.venv/bin/swim-flow
export MUJOCO_GL=egl
for lat in $LATENCIES; do
    for deployment in swim direct; do
        (
            for task in packing reaching grasping; do
                "$SF" trials --dataflow "dataflows/$deployment.yaml" --task "$task" --n "$N" \
                    --extra-latency-ms "$lat" --out "runs/trials/$deployment-$task-${lat}ms" --no-progress "$@" \
                    > "runs/trials/$deployment-$task-${lat}ms.out" 2>&1 || echo "[compare] $deployment $task ${lat} ms failed"
            done
        ) &
    done
    wait
done
"$SF" trials --table runs/trials/*-*ms | tee runs/trials/table.md
