"""Key reduction of Blender F-curves: the fewest Bezier keys whose curve stays
within a maximum value error of the original at every frame and quarter frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kernel.curves import HermiteCurve, simplify
from .actions import key_values, rewrite_range, sample

#: Samples per frame where the error is checked (every frame and quarter frame).
SAMPLES_PER_FRAME = 4


@dataclass(frozen=True)
class SimplifyResult:
    keys_before: int
    keys_after: int
    max_error: float


def sample_frames(first: float, last: float) -> np.ndarray:
    count = round((last - first) * SAMPLES_PER_FRAME) + 1
    return np.linspace(first, last, count)


def write_curve(fcurve, curve: HermiteCurve, first: float, last: float) -> None:
    """Replace the keys of ``fcurve`` in [first, last] by the spline's knots, with
    its handles: ALIGNED for a smooth spline, FREE where tangents break."""
    rewrite_range(
        fcurve,
        curve.knots,
        curve.values,
        first,
        last,
        handles=curve.handles(),
        handle_type="ALIGNED" if curve.smooth else "FREE",
    )


def simplify_fcurve(fcurve, tolerance: float, first=None, last=None) -> SimplifyResult:
    """Reduce the keys of ``fcurve`` between ``first`` and ``last`` (default: its
    first and last key) so that its value stays within ``tolerance`` of what it
    was, at every frame and quarter frame. Keys outside stay as they were."""
    keys = key_values(fcurve)
    if len(keys) < 3:
        return SimplifyResult(len(keys), len(keys), 0.0)
    first = keys[0, 0] if first is None else first
    last = keys[-1, 0] if last is None else last
    frames = sample_frames(first, last)
    targets = sample(fcurve, frames)
    inside = keys[(keys[:, 0] >= first) & (keys[:, 0] <= last), 0]
    candidates = np.unique(np.concatenate([np.arange(np.ceil(first), np.floor(last) + 1), inside]))
    candidates = candidates[(candidates >= first) & (candidates <= last)]
    curve = simplify(frames, targets, tolerance, candidates)
    before = len(keys)
    if len(curve.knots) >= len(inside):
        return SimplifyResult(before, before, 0.0)
    write_curve(fcurve, curve, first, last)
    error = float(np.abs(sample(fcurve, frames) - targets).max())
    return SimplifyResult(before, len(fcurve.keyframe_points), error)
