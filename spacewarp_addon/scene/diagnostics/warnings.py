"""The warnings of a Spacewarp lattice as arrays and lists (no drawing here):
its cells coloured by stretch, the controls' source and warped paths with a dot
per frame coloured by the stretch there, and per control the frames where a
warning applies. The panel, the overlay and the batch report share them, all
from the lattice as its settings evaluate it (interpolation and Outside mode)."""

from __future__ import annotations

from collections.abc import Callable

import bpy

import numpy as np

from ...kernel import Lattice, StretchThresholds, cell_stretch, deform, point_stretch
from ...kernel.overlay import (
    DEFAULT_COLORS,
    OverlayGeometry,
    lattice_cells,
    motion_paths,
    severity,
)
from ..capture.samples import SampleSet, has_samples, stored_samples
from ..feet.plants import plant_setup_of
from ..lattice.lattice_object import kernel_lattice, warp_options
from .skate_risks import footskate, footskate_warnings, risk_geometry

#: The kinds of warning, in the order the panel lists them.
WARNING_KINDS = ("stretch", "shrink", "fold", "outside", "overreach", "slide")

#: (key, value) per lattice object name and product ("geometry", "warnings").
_cache: dict = {}


def _cached(
    context: bpy.types.Context,
    lattice_object: bpy.types.Object,
    product: str,
    extra_key: object,
    compute: Callable[[Lattice], object],
):
    """``compute(lattice)`` for the lattice as Blender evaluates it now, kept
    until the lattice, its settings or ``extra_key`` change."""
    options = warp_options(lattice_object.spacewarp)
    lattice = kernel_lattice(lattice_object, context.evaluated_depsgraph_get(), **options)
    key = (
        tuple(options.items()),
        lattice.matrix_world.tobytes(),
        lattice.points.tobytes(),
        extra_key,
    )
    slot = (lattice_object.name, product)
    cached = _cache.get(slot)
    if cached is not None and cached[0] == key:
        return cached[1]
    value = compute(lattice)
    _cache[slot] = (key, value)
    return value


def warning_geometry(
    context: bpy.types.Context,
    lattice_object: bpy.types.Object,
    thresholds: StretchThresholds,
    colors: np.ndarray = DEFAULT_COLORS,
) -> tuple[OverlayGeometry, OverlayGeometry, OverlayGeometry] | None:
    """(cells, paths, foot-skate risks) geometry of ``lattice_object`` as Blender
    evaluates it now, cached until the lattice or the thresholds change; None
    without samples."""
    if not has_samples(lattice_object):
        return None

    def compute(lattice: Lattice):
        samples = stored_samples(lattice_object)
        source = samples.world_matrices()[..., :3, 3]
        flat = source.reshape(-1, 3)
        warped = deform(lattice, flat).reshape(source.shape)
        cell_severity = severity(cell_stretch(lattice, thresholds), thresholds)
        cells = lattice_cells(lattice, cell_severity, colors)
        points = severity(point_stretch(lattice, flat, thresholds), thresholds)
        paths = motion_paths(source, warped, points.reshape(source.shape[:2]), colors)
        risks = risk_geometry(footskate(context, lattice_object), colors)
        return cells, paths, risks

    key = (thresholds, np.asarray(colors).tobytes())
    return _cached(context, lattice_object, "geometry", key, compute)


def control_warnings(
    context: bpy.types.Context, lattice_object: bpy.types.Object, thresholds: StretchThresholds
) -> list[dict]:
    """[{kind, control, frames (whole frame numbers)}] of every warning of the
    lattice as it is now: "stretch", "shrink", "fold" and "outside" per control
    where its source positions meet them, then the foot-skate risks
    ("overreach", "slide", with their ``bone``). Cached like the geometry; the
    list returned is the caller's own."""
    if not has_samples(lattice_object):
        return []

    def compute(lattice: Lattice):
        samples = stored_samples(lattice_object)
        out = stretch_warnings(lattice, lattice_object, samples, thresholds)
        return out + footskate_warnings(footskate(context, lattice_object))

    key = (thresholds, lattice_object.spacewarp.plants)
    return [dict(w) for w in _cached(context, lattice_object, "warnings", key, compute)]


def stretch_warnings(
    lattice: Lattice,
    lattice_object: bpy.types.Object,
    samples: SampleSet,
    thresholds: StretchThresholds,
) -> list[dict]:
    """[{kind, control, frames (whole frame numbers)}] per control of ``samples``
    (the lattice object's captured motion), in their order, where its source
    positions meet "stretch", "shrink", "fold" or "outside" in kernel lattice
    ``lattice``: the lattice object's as it is now, or a variation of it. The
    legs captured to keep the feet planted are not the user's: left out."""
    source = samples.world_matrices()[..., :3, 3]
    f, c = source.shape[:2]
    flat = source.reshape(-1, 3)
    stretch = point_stretch(lattice, flat, thresholds)
    masks = {
        "stretch": stretch.stretched,
        "shrink": stretch.shrunk,
        "fold": stretch.folded,
        "outside": lattice.outside_distance(flat) > 0,
    }
    frames = samples.frames.astype(int)
    added = set(plant_setup_of(lattice_object).added)
    out = []
    for j, ref in enumerate(samples.controls):
        if ref.label in added:
            continue
        for kind, mask in masks.items():
            hit = mask.reshape(f, c)[:, j]
            if hit.any():
                out.append({"kind": kind, "control": ref.label, "frames": frames[hit].tolist()})
    return out


def warnings(
    context: bpy.types.Context, lattice_object: bpy.types.Object, thresholds: StretchThresholds
) -> dict:
    """Per warning kind ("stretch", "shrink", "fold", "outside", and the foot-skate
    risks "overreach" and "slide"), the frames where some control meets it."""
    out: dict[str, set] = {kind: set() for kind in WARNING_KINDS}
    for warning in control_warnings(context, lattice_object, thresholds):
        out.setdefault(warning["kind"], set()).update(warning["frames"])
    return {kind: sorted(frames) for kind, frames in out.items() if frames}
