#!/usr/bin/env bash
# Sets up the environment (first run only) and runs the main job.
# For now: the ProDMP demo, which writes a plot of sampled trajectories to outputs/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup_env.sh"
cd "$root"
exec "${TCE_VENV:-$root/.venv}/bin/python" -m torchrl_tce.demos.prodmp_samples "$@"
