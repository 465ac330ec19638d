#!/usr/bin/env bash
# Sets up the environment (first run only) and runs the main job: TCE training on the default
# task (Meta-World reach-v3, configs/tce_metaworld_reach.yaml). Extra arguments are config
# overrides, e.g. `bash scripts/run_main.sh train.total_env_steps=200000 seed=1`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup_env.sh"
cd "$root"
exec "${TCE_VENV:-$root/.venv}/bin/python" -m torchrl_tce.train --config configs/tce_metaworld_reach.yaml "$@"
