#!/usr/bin/env bash
# Create .venv and install tagrl with its test and dev extras.
# torch==2.13.0 goes first: on these machines that pin is a local CPU wheel, while a bare
# `torch` requirement (RLlib's) would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:-python3}

pip_install() {  # quiet pip; keeps pip's exit status (pipefail), drops local-index noise
  .venv/bin/python -m pip install -q "$@" 2>&1 | { grep -v "^WARNING: Location" || true; }
}

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $python" >&2
  "$python" -m venv .venv
fi
pip_install --upgrade pip
echo "setup: installing torch==2.13.0 (CPU) and tagrl[dev]" >&2
pip_install torch==2.13.0
pip_install -e ".[dev]"
.venv/bin/python -c "import torch, numba, ray, pettingzoo; print('setup: ok, torch', torch.__version__)" >&2
touch .venv/.installed
