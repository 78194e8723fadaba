"""Benchmark crowd variations: 100 variations of a 1,000-frame mocap clip, the
time per variation in one process and with the batch's --workers, side by side
with one plain bake of the same clip (a preset) measured in the same run; the
cost of one more variation (the difference between the two runs, per extra
variation); and Keep Keys' handle fit on the clip's channels (a key on every
frame) as banded solves against the dense least squares they replaced.

Usage: .venv/bin/python scripts/bench_variations.py [--count 100] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BATCH = ROOT / "scripts" / "spacewarp_batch.py"
# The shared motion library beside the checkout (or beside the worktrees' folder).
DATA = next(
    (p / "shared" / "data" / "bvh" for p in ROOT.parents if (p / "shared" / "data").is_dir()),
    ROOT.parent / "shared" / "data" / "bvh",
)
CLIP = DATA / "cmu_131_03_start_hop_stop.bvh"
PRESET = ROOT / "demo" / "curve_walk.json"


def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


#: Seconds of processor time of each command ``timed`` ran, in order (the
#: machine's load stretches wall-clock time; this much less).
CPU: list[float] = []


def timed(command) -> float:
    """Wall-clock seconds of ``command`` (its processor seconds into ``CPU``)."""
    start, cpu = time.perf_counter(), _child_cpu()
    result = subprocess.run([str(c) for c in command], capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(result.stderr[-2000:])
    CPU.append(_child_cpu() - cpu)
    return time.perf_counter() - start


def bvh_motion(path: Path) -> np.ndarray:
    """(F, C) channel values of a BVH file's motion."""
    lines = path.read_text().partition("MOTION")[2].strip().splitlines()
    return np.array([line.split() for line in lines[2:] if line.strip()], dtype=float)


def fit_seconds(clip: Path, channels: int = 6) -> tuple[float, float]:
    """Seconds per channel of Keep Keys' handle fit (keys on every frame, values
    kept, samples at every frame and half frame), (banded, dense), the dense
    least squares being the tests' reference (tests/test_kernel_banded.py)."""
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "tests"))
    from test_kernel_banded import dense_fit

    from spacewarp_addon.kernel.curves import evaluate, finite_difference_slopes, fit

    motion = bvh_motion(clip)
    frames = np.arange(1.0, len(motion) + 1)
    samples = np.linspace(frames[0], frames[-1], 2 * len(frames) - 1)
    cases = []
    for column in np.linspace(0, motion.shape[1] - 1, channels).astype(int):
        per_frame = motion[:, column]
        wanted = evaluate(frames, per_frame, finite_difference_slopes(frames, per_frame), samples)
        cases.append((frames, samples, wanted, per_frame + 1e-3 * np.sin(frames)))
    seconds = []
    for solve in (fit, dense_fit):
        start = time.perf_counter()
        for knots, at, wanted, values in cases:
            solve(knots, at, wanted, values=values)
        seconds.append((time.perf_counter() - start) / len(cases))
    return seconds[0], seconds[1]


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
    if args.count > 1:
        extra = (together - single) / (args.count - 1)
        extra_cpu = (CPU[1] - CPU[0]) / (args.count - 1)
        print(
            f"  one more variation (in one process):    {extra:7.2f} s "
            f"(processor time {extra_cpu:.2f} s; {CPU[1] / args.count:.2f} s each "
            f"of the {args.count}, {CPU[1] / CPU[0]:.2f}x the reference's {CPU[0]:.2f} s)"
        )
    banded, dense = fit_seconds(args.clip)
    print(
        f"  Keep Keys handle fit per channel ({len(bvh_motion(args.clip))} keys): banded "
        f"{banded * 1e3:.2f} ms, dense {dense * 1e3:.0f} ms ({dense / banded:.0f}x faster)"
    )


if __name__ == "__main__":
    main([str(a) for a in sys.argv[1:]])
