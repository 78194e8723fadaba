"""What the benchmark scripts share: the median time of repeated runs."""

from __future__ import annotations

import time

import numpy as np


def median_time(run, repeat: int) -> float:
    """Median seconds of ``repeat`` calls of ``run()``."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return float(np.median(times))
