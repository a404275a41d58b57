#!/usr/bin/env bash
# The style and type gates (run by .ci/run): ruff on everything (ruff.toml), mypy on the pure
# modules (mypy.ini lists them). Both from .venv, pinned in requirements.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check -q .
.venv/bin/mypy
