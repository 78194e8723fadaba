#!/usr/bin/env bash
# Run Spacewarp's whole test suite. On first run it creates .venv with
# Python 3.11 and the pinned requirements (bpy 5.0.1, numpy, pytest, ruff).
# Extra arguments go to pytest, e.g. scripts/run_tests.sh -k kernel
#
# SPACEWARP_BLENDER chooses the Blender releases to run the suite on, from
# "5.0" (.venv, requirements.txt) and "4.5" (.venv-4.5, requirements-4.5.txt,
# Blender 4.5 LTS): by default "5.0", and "5.0 4.5" in CI (CI=true).
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ -n ${CI:-} ]]; then default="5.0 4.5"; else default="5.0"; fi
releases=${SPACEWARP_BLENDER:-$default}
source scripts/ensure_venv.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
for release in $releases; do
  case $release in
    5.0) VENV=.venv REQUIREMENTS=requirements.txt ;;
    4.5) VENV=.venv-4.5 REQUIREMENTS=requirements-4.5.txt ;;
    *) echo "SPACEWARP_BLENDER: unknown release '$release' (5.0 or 4.5)" >&2; exit 2 ;;
  esac
  source scripts/ensure_venv.sh
  echo "== Blender $release ($VENV) ==" >&2
  "$VENV"/bin/python -m pytest "$@"
done
