#!/usr/bin/env bash
# Run Spacewarp's whole test suite. On first run it creates .venv with
# Python 3.11 and the pinned requirements (bpy 5.0.1, numpy, pytest, ruff).
# Extra arguments go to pytest, e.g. scripts/run_tests.sh -k kernel
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/ensure_venv.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
exec .venv/bin/python -m pytest "$@"
