#!/usr/bin/env bash
# Run the test suite in .venv (set up by scripts/setup.sh). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
# What the browser test needs (chromium, node, tests/browser's npm packages): a quick check when
# they are there, so `setup.sh && test.sh` works on a fresh machine.
bash scripts/setup_browser.sh
exec .venv/bin/python -m pytest -q "$@" tests
