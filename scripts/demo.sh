#!/usr/bin/env bash
# The Quick start demo: warp a real CMU walk clip with a bundled preset that bends
# its straight path into a curve and lifts the middle of it, then bake it.
# Writes demo_output/walk_warped.blend, report.json and plot.png. Sets up .venv
# on first run (like scripts/run_tests.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/ensure_venv.sh
mkdir -p demo_output
exec .venv/bin/python scripts/spacewarp_batch.py tests/data/cmu_12_03_walk.bvh \
  --preset demo/curve_walk.json --frames 2:566 \
  -o demo_output/walk_warped.blend --report demo_output/report.json --plot demo_output/plot.png
