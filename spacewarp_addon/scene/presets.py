"""Warp presets on Blender lattice objects: saving a Spacewarp lattice's warp in
box fractions, and applying a preset to one (any size, any frame range)."""

from __future__ import annotations

import numpy as np

from ..kernel.preset import Preset, PresetError
from .lattice_object import is_animated, kernel_lattice, write_points
from .warp import lattices_at

#: Normalised times an animated lattice is sampled at when saved.
SAVE_TIMES = np.linspace(0.0, 1.0, 9)


def _frame(settings, time: float) -> float:
    return settings.frame_start + time * (settings.frame_end - settings.frame_start)


def preset_of(context, lattice_object) -> Preset:
    """The warp of a Spacewarp lattice as a preset (keyed over normalised time
    when the lattice is animated)."""
    settings = lattice_object.spacewarp
    times = SAVE_TIMES if is_animated(lattice_object) else np.array([0.0])
    frames = [_frame(settings, t) for t in times]
    lattices = lattices_at(context, lattice_object, frames)
    if len(lattices) == 1:
        times = np.array([0.0])
    return Preset.from_lattices(
        lattices, times, settings.interpolation, settings.padding, settings.orientation
    )


def apply_preset(lattice_object, preset: Preset) -> None:
    """Deform the lattice object by the preset; keyed over its frame range when
    the preset is. Raises PresetError (nothing changed) on a resolution mismatch."""
    data = lattice_object.data
    resolution = (data.points_u, data.points_v, data.points_w)
    if resolution != preset.resolution:
        raise PresetError(
            f"preset field 'resolution': the preset is {preset.resolution}, "
            f"the lattice '{lattice_object.name}' is {resolution}"
        )
    rest = kernel_lattice(lattice_object)
    rest = rest.with_points(rest.rest_points)
    if not preset.animated:
        write_points(lattice_object, preset.applied(rest))
        return
    settings = lattice_object.spacewarp
    for time in preset.times:
        write_points(lattice_object, preset.applied(rest, time))
        frame = _frame(settings, time)
        for point in data.points:
            point.keyframe_insert("co_deform", frame=frame)
