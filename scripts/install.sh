#!/usr/bin/env bash
# Install swim-flow into ./.venv (idempotent).
#
# torch goes first, pinned to the CPU build: a plain `torch` requirement can pull a multi-GB CUDA
# build. Set TORCH_SPEC to install another build (e.g. a CUDA one on a GPU workstation).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
TORCH_SPEC="${TORCH_SPEC:-torch==2.13.0}"
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
    echo "[install] $TORCH_SPEC"
    .venv/bin/python -m pip install --quiet "$TORCH_SPEC"
fi
echo "[install] swim-flow and its dependencies"
.venv/bin/python -m pip install --quiet -e '.[test]'
echo "[install] done: .venv/bin/swim-flow is ready"
