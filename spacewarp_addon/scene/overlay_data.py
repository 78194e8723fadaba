"""The viewport warnings of a Spacewarp lattice as arrays (no drawing here):
its cells coloured by stretch, and the controls' source and warped paths with a
dot per frame coloured by the stretch there."""

from __future__ import annotations

import numpy as np

from ..kernel import cell_stretch, deform, point_stretch
from ..kernel.overlay import DEFAULT_COLORS, OverlayGeometry, lattice_cells, motion_paths, severity
from .capture import SampleSet
from .lattice_object import SAMPLES_KEY, kernel_lattice, warp_options

_cache: dict = {}


def warning_geometry(
    context, lattice_object, thresholds, colors=DEFAULT_COLORS
) -> tuple[OverlayGeometry, OverlayGeometry] | None:
    """(cells, paths, foot-skate risks) geometry of ``lattice_object`` as Blender
    evaluates it now, cached until the lattice or the thresholds change; None
    without samples."""
    if SAMPLES_KEY not in lattice_object:
        return None
    options = warp_options(lattice_object.spacewarp)
    lattice = kernel_lattice(lattice_object, context.evaluated_depsgraph_get(), **options)
    key = (
        lattice_object.name,
        tuple(options.items()),
        lattice.matrix_world.tobytes(),
        lattice.points.tobytes(),
        thresholds,
        np.asarray(colors).tobytes(),
    )
    cached = _cache.get(lattice_object.name)
    if cached is not None and cached[0] == key:
        return cached[1]
    samples = SampleSet.from_idprop(lattice_object[SAMPLES_KEY])
    source = samples.world_matrices()[..., :3, 3]
    flat = source.reshape(-1, 3)
    warped = deform(lattice, flat).reshape(source.shape)
    cells = lattice_cells(lattice, severity(cell_stretch(lattice, thresholds), thresholds), colors)
    points = severity(point_stretch(lattice, flat, thresholds), thresholds).reshape(
        source.shape[:2]
    )
    from .footskate_data import footskate, risk_geometry

    risks = risk_geometry(footskate(context, lattice_object), colors)
    geometry = (cells, motion_paths(source, warped, points, colors), risks)
    _cache[lattice_object.name] = (key, geometry)
    return geometry


def warnings(context, lattice_object, thresholds) -> dict:
    """Per warning kind ("stretch", "shrink", "fold", "outside", and the foot-skate
    risks "overreach" and "slide"), the frames where some control meets it, from
    the lattice as it is now."""
    samples = SampleSet.from_idprop(lattice_object[SAMPLES_KEY])
    settings = lattice_object.spacewarp
    lattice = kernel_lattice(
        lattice_object, context.evaluated_depsgraph_get(), **warp_options(settings)
    )
    source = samples.world_matrices()[..., :3, 3]
    f, c = source.shape[:2]
    report = point_stretch(lattice, source.reshape(-1, 3), thresholds)
    outside = lattice.outside_distance(source.reshape(-1, 3)) > 0
    frames = samples.frames.astype(int)
    out = {}
    for kind, mask in (
        ("stretch", report.stretched),
        ("shrink", report.shrunk),
        ("fold", report.folded),
        ("outside", outside),
    ):
        hit = mask.reshape(f, c).any(axis=1)
        if hit.any():
            out[kind] = frames[hit].tolist()
    from .footskate_data import footskate, footskate_warnings

    for risk in footskate_warnings(footskate(context, lattice_object)):
        merged = sorted(set(out.get(risk["kind"], [])) | set(risk["frames"]))
        out[risk["kind"]] = merged
    return out
