#!/usr/bin/env bash
# Create .venv (Python 3.11) and install the pinned requirements and the project's packages.
# Quiet by design: pip prints only errors (-qq also hides warnings about this machine's own
# pip configuration), so a fresh set-up shows a few lines.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
export PIP_DISABLE_PIP_VERSION_CHECK=1
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $("$PY" --version)"
  "$PY" -m venv .venv
fi
echo "setup: installing requirements.txt into .venv"
.venv/bin/python -m pip install -qq --upgrade pip
.venv/bin/python -m pip install -qq -r requirements.txt
# The example estimator plugins (tps, idw): a package of their own, registered only through its
# entry points, as a user's would be; the study runs them beside the built-ins.
echo "setup: installing the example plugins (examples/tissue_baselines)"
.venv/bin/python -m pip install -qq --no-deps -e examples/tissue_baselines
echo "setup: done ($(.venv/bin/python -m pip list --format=freeze 2>/dev/null | wc -l) packages; executables in .venv/bin)"
