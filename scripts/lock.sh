#!/usr/bin/env bash
# `make lock`: re-resolve requirements.lock from pyproject.toml's [dev] extra and scripts/lock.in
# with today's index, regenerate the cluster's runtime env from it, rebuild .venv from the new
# lock and run the whole suite. Commit the new lock only when all of that passed.
# torch 2.13.0+cpu comes from the local wheel on these machines; elsewhere give PyTorch's CPU
# index: PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu make lock
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:-python3}
tools=.venv-lock  # pip-tools lives apart from .venv, so it is not part of the locked set
if [ ! -x "$tools/bin/pip-compile" ]; then
  echo "lock: creating $tools with pip-tools" >&2
  "$python" -m venv "$tools"
  "$tools/bin/python" -m pip install -q "pip-tools==7.7.0" 2>&1 | { grep -v "^WARNING: Location" || true; }
fi
echo "lock: resolving requirements.lock (pip-compile --upgrade)" >&2
"$tools/bin/pip-compile" --quiet --upgrade --extra dev --strip-extras --allow-unsafe \
  --no-emit-index-url --no-emit-find-links --output-file requirements.lock \
  pyproject.toml scripts/lock.in 2>&1 | { grep -v "^WARNING: Location" || true; }
# [dev] pulls tagrl[test] in, so pip-compile pins tagrl itself at this checkout's path: drop
# that line and its comments (setup.sh installs tagrl from the work tree, after the lock).
sed -i '/^tagrl @ /,/^[^ ]/{/^tagrl @ /d;/^    #/d}' requirements.lock
echo "lock: rebuilding .venv from it" >&2
rm -rf .venv
bash scripts/setup.sh "$python"
echo "lock: regenerating deploy/runtime-env.yaml and deploy/kuberay/rayjob.yaml's pip list" >&2
.venv/bin/python scripts/lock.py runtime-env --write
echo "lock: running the suite (make test); commit requirements.lock and deploy/ if it passes" >&2
make test
git --no-pager diff --stat -- requirements.lock deploy/
