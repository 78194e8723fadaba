"""Key reduction of Blender F-curves: the fewest Bezier keys whose curve stays
within a maximum value error of the original at every frame and quarter frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kernel.channels import channel_tolerance
from ..kernel.curves import HermiteCurve, simplify
from .actions import channelbag, key_values, rewrite_range, sample
from .controls import ControlRef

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


@dataclass(frozen=True)
class SimplifySummary:
    """What ``simplify_fcurves`` did: curves simplified and their keys."""

    curves: int
    keys_before: int
    keys_after: int


def editable_fcurves(fcurves) -> list:
    """The F-curves that may be changed: not locked, not from a library."""
    return [fc for fc in fcurves if fc.id_data.library is None and not fc.lock]


def simplify_fcurves(
    fcurves, location_tolerance: float, rotation_tolerance: float, first=None, last=None
) -> SimplifySummary:
    """Simplify each editable F-curve within its channel's tolerance
    (``channel_tolerance``: scene units for locations and other values, degrees
    as a whole rotation for rotations); see ``simplify_fcurve``."""
    before = after = 0
    curves = editable_fcurves(fcurves)
    for fcurve in curves:
        channel = fcurve.data_path.rpartition(".")[2]
        tolerance = channel_tolerance(
            channel, fcurve.array_index, location_tolerance, rotation_tolerance
        )
        result = simplify_fcurve(fcurve, tolerance, first, last)
        before += result.keys_before
        after += result.keys_after
    return SimplifySummary(len(curves), before, after)


def baked_fcurves(lattice_object) -> tuple[list, tuple[int, int]]:
    """The transform F-curves of a Spacewarp lattice's controls, and its frame range."""
    settings = lattice_object.spacewarp
    refs = [ControlRef(c.target.name, c.bone) for c in settings.controls if c.target]
    curves = [fc for ref in refs for fc in ref.transform_fcurves()]
    return curves, (settings.frame_start, settings.frame_end)


def object_fcurves(ob) -> list | None:
    """Every F-curve of the object's active action and slot; None without one."""
    adt = ob.animation_data if ob is not None else None
    if adt is None or adt.action is None:
        return None
    bag = channelbag(ob, create=False)
    return list(bag.fcurves) if bag else []
