#!/usr/bin/env bash
# Create .venv holding exactly requirements.lock (the tested, fully pinned set), then tagrl
# itself with no dependency resolution of its own. `make lock` refreshes the lock.
# The lock pins torch==2.13.0+cpu: on these machines a local CPU wheel, while a bare `torch`
# (RLlib's requirement) would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:-python3}

pip_install() {  # quiet pip; keeps pip's exit status (pipefail), drops local-index noise
  .venv/bin/python -m pip install -q --disable-pip-version-check "$@" 2>&1 \
    | { grep -v "^WARNING: Location" || true; }
}

if [ -x .venv/bin/python ] && ! .venv/bin/python scripts/lock.py check 2>/dev/null; then
  echo "setup: .venv differs from requirements.lock; installing the lock over it" >&2
fi
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $python" >&2
  "$python" -m venv .venv
fi
echo "setup: installing requirements.lock ($(grep -ci '^[a-z0-9].*==' requirements.lock) pins)" >&2
pip_install -c requirements.lock pip setuptools
pip_install -r requirements.lock || {
  echo "setup: could not install requirements.lock; torch==2.13.0+cpu comes from a local wheel" \
       "here, elsewhere from PyTorch's CPU index:" \
       "PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu make setup" >&2
  exit 1
}
pip_install --no-deps --no-build-isolation -e .
# Anything installed before that the lock does not hold goes, so the venv is the lock exactly.
extra=$(.venv/bin/python scripts/lock.py check 2>&1 | sed -n 's/^lock: not in the lock: \([^=]*\)==.*/\1/p')
if [ -n "$extra" ]; then
  echo "setup: removing what the lock does not hold: $extra" >&2
  # shellcheck disable=SC2086
  .venv/bin/python -m pip uninstall -q -y $extra
fi
.venv/bin/python scripts/lock.py check || { echo "setup: .venv is not requirements.lock" >&2; exit 1; }
.venv/bin/python -m pip check >&2
.venv/bin/python -c "import torch, numba, ray, pettingzoo; print('setup: ok, torch', torch.__version__)" >&2
touch .venv/.installed
