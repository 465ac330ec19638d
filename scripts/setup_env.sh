#!/usr/bin/env bash
# Creates (once) the project's virtual environment in .venv and installs the package with its
# dev and ray extras. torch is installed only when missing; TORCH_SPEC chooses the build
# (default: the CPU wheel torch==2.13.0).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${TCE_VENV:-$root/.venv}"
bash "$root/scripts/install_system_deps.sh"
py="$venv/bin/python"
if [ ! -x "$py" ]; then
    python3 -m venv "$venv"
    "$py" -m pip install -q --upgrade pip >/dev/null
fi
if ! "$py" -c "import torch" >/dev/null 2>&1; then
    "$py" -m pip install -q "${TORCH_SPEC:-torch==2.13.0}"
fi
stamp="$venv/.tce-installed"
if [ ! -f "$stamp" ] || [ "$root/pyproject.toml" -nt "$stamp" ]; then
    "$py" -m pip install -q -e "$root[dev,ray]"
    touch "$stamp"
fi
