#!/usr/bin/env bash
# Sets up the environment (first run only) and runs the whole test suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup_env.sh"
cd "$root"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
exec "${TCE_VENV:-$root/.venv}/bin/python" -m pytest -q "$@"
