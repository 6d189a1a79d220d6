#!/usr/bin/env bash
# Idempotent set-up: a virtual environment in .venv with the CPU build of torch, then the package.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  # torch first and pinned: a looser spec would pull a multi-GB CUDA build.
  .venv/bin/pip install -q "torch==2.13.0"
fi
if ! .venv/bin/python -c "import torchrl_diffil, torchrl, dm_control, pytest, sklearn, ot, hydra_plugins.hydra_joblib_launcher, rliable.library" 2>/dev/null; then
  .venv/bin/pip install -q -e ".[test]"
fi
