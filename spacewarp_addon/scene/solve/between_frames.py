"""The warp between frames: the source evaluated at quarter frames (Blender's
subframes), warped and solved as at whole frames, so that a bake reports the
error of its curves where they play between the frames it fitted, against
the motion there, not against an interpolation of whole-frame samples.

Measured for the controls whose curves a bake leaves sparse (Keep Keys, or a
simplified bake), where the channels follow the hierarchy alone: not for
controls below constraint-driven parents (their corrected parents are known
at whole frames only) nor for feet kept planted (their targets are held at
whole frames). Shapes: S subframes; (S, 4, 4) world matrices per control.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import bpy

import numpy as np

from ..blender.controls import ControlRef
from ..capture.samples import SampleSet, capture
from ..feet.plants import PlantSetup
from ..lattice.lattice_object import is_animated, lattices_at, warp_options
from .warp import KEEP_AXIS, ControlSolution, solve, warp_targets

#: Where between two frames the curves are measured.
QUARTERS = (0.25, 0.5, 0.75)


@dataclass
class BetweenFrames:
    """Solutions at ``frames`` (S,), the quarter frames of a bake's range, by control."""

    frames: np.ndarray
    solutions: dict[ControlRef, ControlSolution]


def quarter_frames(frames: np.ndarray) -> np.ndarray:
    """(3 (F - 1),) the quarter, half and three-quarter frames between ``frames`` (F,)."""
    frames = np.asarray(frames, dtype=float)
    return np.sort(np.concatenate([frames[:-1] + q for q in QUARTERS]))


def _planted_labels(lattice_object: bpy.types.Object, setup: PlantSetup | None) -> set[str]:
    """Controls whose targets keeping the feet planted changes: FK legs and
    their roots, and IK feet held through an animated lattice."""
    labels = set(setup.added)
    if not lattice_object.spacewarp.plants:
        return labels
    if is_animated(lattice_object):
        labels |= {foot.label for foot in setup.ik_feet}
    for leg in setup.legs:
        labels.add(leg.label)
        if leg.root:
            labels.add(f"{leg.armature}:{leg.root}")
    return labels


def keyed_on_every_frame(ref: ControlRef, frames: np.ndarray) -> bool:
    """Whether every transform F-curve of ``ref`` has a key on every frame of
    ``frames`` (mocap): its curves play between frames as the source's did."""
    curves = ref.transform_fcurves()
    if not curves:
        return False
    first, last = frames[0] - 1e-3, frames[-1] + 1e-3
    for fcurve in curves:
        keys = np.empty(2 * len(fcurve.keyframe_points))
        fcurve.keyframe_points.foreach_get("co", keys)
        key_frames = keys[0::2]
        if ((key_frames >= first) & (key_frames <= last)).sum() < len(frames):
            return False
    return True


def warp_between(
    context: bpy.types.Context,
    lattice_object: bpy.types.Object,
    samples: SampleSet,
    refs: Sequence[ControlRef],
    setup: PlantSetup | None,
) -> BetweenFrames | None:
    """The warp of ``refs`` (controls of ``samples``) at the quarter frames of
    the samples' range, evaluated now (the source state), leaving out the
    controls whose targets the feet's planting changes; None when none is left
    or the range has a single frame."""
    planted = _planted_labels(lattice_object, setup)
    chosen = [ref for ref in refs if ref.label not in planted]
    if not chosen or len(samples.frames) < 2:
        return None
    frames = quarter_frames(samples.frames)
    between = capture(context, chosen, frames)
    settings = lattice_object.spacewarp
    lattices = lattices_at(context, lattice_object, frames, **warp_options(settings))
    targets, _, _ = warp_targets(
        lattices, between.world_matrices(), KEEP_AXIS[settings.orthogonalize]
    )
    solutions = solve(between, targets)
    return BetweenFrames(frames, {s.ref: s for s in solutions})
