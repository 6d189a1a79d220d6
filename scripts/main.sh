#!/usr/bin/env bash
# The main job: set up, then run the DIFF-IL recipe on its default scenario (extra args are
# hydra overrides, e.g. `bash scripts/main.sh scenario=pend-to-cs`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} WANDB_MODE=${WANDB_MODE:-offline}
exec .venv/bin/python recipes/diffil.py "$@"
