#!/usr/bin/env bash
# Set up, then run the test suite. Fails when a test fails or when no test is collected.
set -uo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh || exit 1
export MUJOCO_GL=${MUJOCO_GL:-egl} WANDB_MODE=${WANDB_MODE:-offline}
if [ $# -eq 0 ]; then set -- tests torchrl_diffil; fi  # torchrl_diffil: its docstring examples (doctests)
.venv/bin/python -m pytest "$@"
rc=$?
if [ $rc -eq 5 ]; then echo "no tests were collected: failing" >&2; exit 1; fi
exit $rc
