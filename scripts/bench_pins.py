"""Pin solve times: 1, 10 and 100 pins on a 4x4x4 and an 8x8x8 lattice, and
whether every pin was met, beside the textbook solve of the same problem
(the full KKT system by least squares) measured in the same run.

Pins are random points inside the box moved by up to a tenth of a cell (the
size of an animator's correction): 10 such pins are met exactly; 100 on a
4x4x4 lattice ask for more than 64 points can do, and the solve meets them
as well as it can without folding a cell. Goal: under 5 ms for 10 pins on
4x4x4, so that it can run while dragging. Each figure is the median of
``--repeat`` solves.

Usage: .venv/bin/python scripts/bench_pins.py [--repeat 20]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import median_time

from spacewarp_addon.kernel import Lattice
from spacewarp_addon.kernel.pins import (
    RIDGE,
    SMOOTH,
    Pins,
    grid_laplacian,
    solve_pins,
    weight_rows,
)

TOLERANCE = 1e-4


def kkt(lattice: Lattice, pins: Pins) -> np.ndarray:
    """The same problem's KKT system solved by least squares (the reference)."""
    rows = weight_rows(lattice, pins.points)
    count = rows.shape[1]
    metric = RIDGE * np.eye(count) + SMOOTH * grid_laplacian(lattice.resolution)
    system = np.block([[metric, rows.T], [rows, np.zeros((len(rows), len(rows)))]])
    rhs = np.concatenate([np.zeros((count, 3)), pins.targets - pins.points])
    return np.linalg.lstsq(system, rhs, rcond=None)[0][:count]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    print("pins  lattice  solve (ms)  KKT lstsq (ms)  ratio  met  largest miss  applied")
    for resolution in ((4, 4, 4), (8, 8, 8)):
        lattice = Lattice.from_box([0.0, 0.0, 1.0], [2.0, 2.0, 2.0], resolution=resolution)
        cell = 2.0 / (resolution[0] - 1)
        solve_pins(lattice, Pins(np.zeros((1, 3)), np.zeros((1, 3)), np.ones(1)))  # warm caches
        for count in (1, 10, 100):
            points = rng.uniform(-0.9, 0.9, size=(count, 3)) + [0.0, 0.0, 1.0]
            targets = points + rng.uniform(-0.1, 0.1, size=points.shape) * cell
            pins = Pins(points, targets, np.ones(count))
            ours = median_time(lambda p=pins, lat=lattice: solve_pins(lat, p), args.repeat)
            reference = median_time(lambda p=pins, lat=lattice: kkt(lat, p), args.repeat)
            solution = solve_pins(lattice, pins)
            met = int((solution.residuals <= TOLERANCE).sum())
            print(
                f"{count:4d}  {'x'.join(map(str, resolution)):7s}  {ours * 1e3:10.2f}  "
                f"{reference * 1e3:14.2f}  {reference / ours:5.1f}  {met:3d}  "
                f"{solution.residuals.max():12.2e}  {solution.damping:6.0%}"
            )
    print("goal: 10 pins on 4x4x4 under 5 ms, every satisfiable pin within 1e-4")


if __name__ == "__main__":
    main()
