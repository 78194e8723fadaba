"""Benchmark crowd variations: 100 variations of a 1,000-frame mocap clip, the
time per variation in one process and with the batch's --workers, side by side
with one plain bake of the same clip (a preset) measured in the same run.

Usage: .venv/bin/python scripts/bench_variations.py [--count 100] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BATCH = ROOT / "scripts" / "spacewarp_batch.py"
CLIP = ROOT.parent / "shared" / "data" / "bvh" / "cmu_131_03_start_hop_stop.bvh"
PRESET = ROOT / "demo" / "curve_walk.json"


def timed(command) -> float:
    start = time.perf_counter()
    result = subprocess.run([str(c) for c in command], capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(result.stderr[-2000:])
    return time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--clip", type=Path, default=CLIP)
    # Mocap keys every frame: all-frames is what a crowd pipeline bakes (Keep Keys
    # on a key per frame pays a dense least-squares fit per channel).
    parser.add_argument("--bake", choices=("all-frames", "keep-keys"), default="all-frames")
    args = parser.parse_args(argv)
    python = sys.executable
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder)
        bake = ["--bake", args.bake]
        single = timed(
            [python, BATCH, args.clip, "--preset", PRESET, *bake, "-o", out / "one.blend"]
        )
        together = timed(
            [python, BATCH, args.clip, "--variations", args.count, "--seed", 1, *bake,
             "-o", out / "crowd.blend"]
        )  # fmt: skip
        share = -(-args.count // args.workers)
        jobs = [
            {"input": str(args.clip), "variations": min(share, args.count - w * share),
             "seed": 1 + w * share, "bake": args.bake, "output": str(out / f"part{w}.blend")}
            for w in range(args.workers) if args.count - w * share > 0
        ]  # fmt: skip
        (out / "jobs.json").write_text(json.dumps(jobs))
        parallel = timed([python, BATCH, "--jobs", out / "jobs.json", "--workers", args.workers])
    print(f"{args.clip.name}, {args.count} variations (default amount, {args.bake} bake)")
    print(f"  one plain bake of the clip (reference):  {single:7.2f} s")
    print(
        f"  {args.count} variations in one process:      {together:7.2f} s "
        f"({together / args.count * 1e3:.0f} ms each, {together / single:.2f}x the reference)"
    )
    print(
        f"  {args.count} variations, --workers {args.workers}:          {parallel:7.2f} s "
        f"({parallel / args.count * 1e3:.0f} ms each, {together / parallel:.2f}x faster)"
    )


if __name__ == "__main__":
    main([str(a) for a in sys.argv[1:]])
