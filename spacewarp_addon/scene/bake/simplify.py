"""Key reduction of Blender F-curves: the fewest Bezier keys whose curve stays
within a maximum value error of the original at every frame and quarter frame."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import bpy

import numpy as np

from ...kernel.channels import channel_tolerance
from ...kernel.curves import HermiteCurve, fit, max_error, refine_spans, simplify
from ..blender.actions import channelbag, is_cyclic, key_values, rewrite_range, sample
from ..blender.controls import ControlRef

#: Samples per frame where the error is checked (every frame and quarter frame).
SAMPLES_PER_FRAME = 4


@dataclass(frozen=True)
class SimplifyResult:
    keys_before: int
    keys_after: int
    max_error: float
    skipped: str = ""  # why the curve was left as it was, where that is worth saying


def sample_frames(first: float, last: float) -> np.ndarray:
    count = round((last - first) * SAMPLES_PER_FRAME) + 1
    return np.linspace(first, last, count)


def write_curve(fcurve: bpy.types.FCurve, curve: HermiteCurve, first: float, last: float) -> None:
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


def simplify_fcurve(
    fcurve: bpy.types.FCurve,
    tolerance: float,
    first: float | None = None,
    last: float | None = None,
) -> SimplifyResult:
    """Reduce the keys of ``fcurve`` between ``first`` and ``last`` (default: its
    first and last key) so that its value stays within ``tolerance`` of what it
    was, at every frame and quarter frame. Keys outside stay as they were."""
    keys = key_values(fcurve)
    if not np.isfinite(keys).all():
        return SimplifyResult(len(keys), len(keys), 0.0, "it has keys that are not numbers")
    if len(keys) < 3:
        return SimplifyResult(len(keys), len(keys), 0.0)
    first = keys[0, 0] if first is None else first
    last = keys[-1, 0] if last is None else last
    frames = sample_frames(first, last)
    return simplify_fcurve_to(fcurve, frames, sample(fcurve, frames), tolerance, first, last)


def simplify_fcurve_to(
    fcurve: bpy.types.FCurve,
    frames: np.ndarray,
    targets: np.ndarray,
    tolerance: float,
    first: float | None,
    last: float | None,
) -> SimplifyResult:
    """``simplify_fcurve`` against given ``targets`` (S,) at ``frames`` (S,)
    (every frame and frames between, in [first, last]): the fewest keys whose
    curve stays within ``tolerance`` of them there. Keys outside stay as they were."""
    keys = key_values(fcurve)
    inside = keys[(keys[:, 0] >= first) & (keys[:, 0] <= last), 0]
    candidates = np.unique(np.concatenate([np.arange(np.ceil(first), np.floor(last) + 1), inside]))
    candidates = candidates[(candidates >= first) & (candidates <= last)]
    curve = simplify(frames, targets, tolerance, candidates)
    before = len(keys)
    if _holds_its_ends(fcurve, keys, first, last) and np.ptp(targets) <= 2.0 * tolerance:
        # A constant within tolerance, and nothing beyond its ends but their
        # values held: one key says it all.
        middle = (float(targets.max()) + float(targets.min())) / 2.0
        curve = HermiteCurve(np.array([float(first)]), np.array([middle]), np.zeros(1))
    if is_cyclic(fcurve) and first <= keys[0, 0] + 1e-4 and last >= keys[-1, 0] - 1e-4:
        # A cycle stays one: its end keys keep their values and share their slope.
        values = np.interp(curve.knots, frames, targets)
        cycle = fit(curve.knots, frames, targets, values=values, periodic=True)
        if max_error(cycle, frames, targets) > tolerance:
            # The knots of broken tangents: the fewest more where one slope
            # at the ends misses.
            cycle = refine_spans(curve.knots, frames, targets, tolerance, candidates, True)
        if max_error(cycle, frames, targets) > tolerance:
            return SimplifyResult(before, before, 0.0)
        curve = cycle
    if len(curve.knots) >= len(inside):
        return SimplifyResult(before, before, 0.0)
    missed = max_error(curve, frames, targets)
    if missed > tolerance and missed > np.abs(sample(fcurve, frames) - targets).max():
        return SimplifyResult(before, before, 0.0)  # fewer keys, and further off
    write_curve(fcurve, curve, first, last)
    error = float(np.abs(sample(fcurve, frames) - targets).max())
    return SimplifyResult(before, len(fcurve.keyframe_points), error)


def _holds_its_ends(fcurve: bpy.types.FCurve, keys: np.ndarray, first: float, last: float) -> bool:
    """Whether [first, last] is the whole curve and it holds its end values
    beyond (constant extrapolation, no modifier): a single key then plays the
    same everywhere."""
    whole = first <= keys[0, 0] + 1e-4 and last >= keys[-1, 0] - 1e-4
    return whole and fcurve.extrapolation == "CONSTANT" and not len(fcurve.modifiers)


@dataclass(frozen=True)
class SimplifySummary:
    """What ``simplify_fcurves`` did: curves simplified and their keys, and the
    curves left as they were with the reason ("rig pose.bones[...].location[0]: ...")."""

    curves: int
    keys_before: int
    keys_after: int
    skipped: tuple[str, ...] = ()


def editable_fcurves(fcurves: Sequence[bpy.types.FCurve]) -> list:
    """The F-curves that may be changed: not locked, not from a library."""
    return [fc for fc in fcurves if fc.id_data.library is None and not fc.lock]


def simplify_fcurves(
    fcurves: Sequence[bpy.types.FCurve],
    location_tolerance: float,
    rotation_tolerance: float,
    first: float | None = None,
    last: float | None = None,
) -> SimplifySummary:
    """Simplify each editable F-curve within its channel's tolerance
    (``channel_tolerance``: scene units for locations and other values, degrees
    as a whole rotation for rotations); see ``simplify_fcurve``."""
    before = after = 0
    skipped = []
    curves = editable_fcurves(fcurves)
    for fcurve in curves:
        channel = fcurve.data_path.rpartition(".")[2]
        tolerance = channel_tolerance(
            channel, fcurve.array_index, location_tolerance, rotation_tolerance
        )
        result = simplify_fcurve(fcurve, tolerance, first, last)
        before += result.keys_before
        after += result.keys_after
        if result.skipped:
            name = f"{fcurve.id_data.name} {fcurve.data_path}[{fcurve.array_index}]"
            skipped.append(f"{name}: {result.skipped}")
    return SimplifySummary(len(curves), before, after, tuple(skipped))


#: Where a Spacewarp lattice keeps the channels its last bake wrote (JSON list of
#: [control label, channel, index]).
WRITTEN_KEY = "_spacewarp_written"


def remember_written(lattice_object: bpy.types.Object, report: object) -> None:
    """Keep which channels a bake wrote (what Simplify on baked channels takes)."""
    written = [[c.label, f.path, f.index] for c in report.controls for f in c.channels]
    lattice_object[WRITTEN_KEY] = json.dumps(written)


def baked_fcurves(lattice_object: bpy.types.Object) -> tuple[list, tuple[int, int]]:
    """The F-curves the lattice's last bake wrote (none before a bake), and its
    frame range: channels the warp did not change are never touched."""
    settings = lattice_object.spacewarp
    curves = []
    for label, channel, index in json.loads(lattice_object.get(WRITTEN_KEY, "[]")):
        ref = ControlRef.parse(label)
        bag = (
            channelbag(ref.object(), create=False) if ref.object_name in bpy.data.objects else None
        )
        fcurve = bag.fcurves.find(ref.data_path_prefix + channel, index=index) if bag else None
        if fcurve is not None:
            curves.append(fcurve)
    return curves, (settings.frame_start, settings.frame_end)


def object_fcurves(ob: bpy.types.Object) -> list | None:
    """Every F-curve of the object's active action and slot; None without one."""
    adt = ob.animation_data if ob is not None else None
    if adt is None or adt.action is None:
        return None
    bag = channelbag(ob, create=False)
    return list(bag.fcurves) if bag else []
