"""Warp presets on Blender lattice objects: saving a Spacewarp lattice's warp in
box fractions, and applying a preset to one (any size, any frame range)."""

from __future__ import annotations

import bpy

import numpy as np

from ..kernel.preset import Preset, PresetError, PresetPin
from .lattice_object import is_animated, kernel_lattice, write_points
from .pins import Pin, solve_lattice, store_pins, stored_pins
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
        lattices,
        times,
        settings.interpolation,
        settings.padding,
        settings.orientation,
        _preset_pins(lattice_object),
    )


def _box(lattice_object):
    """(local-to-world (4, 4), box corner (3,), box extent (3,)) of the rest box."""
    rest = kernel_lattice(lattice_object)
    return rest.matrix_world, rest.box_corner_local, rest.box_extent_local


def _preset_pins(lattice_object) -> tuple[PresetPin, ...]:
    """The lattice's pins in box fractions and normalised time, each control as
    its index among the lattice's controls."""
    settings = lattice_object.spacewarp
    labels = [item.label for item in settings.controls]
    matrix, corner, extent = _box(lattice_object)
    inverse = np.linalg.inv(matrix)
    span = max(settings.frame_end - settings.frame_start, 1)
    out = []
    for pin in stored_pins(settings):
        if pin.control not in labels:
            continue
        local = inverse[:3, :3] @ np.array(pin.target) + inverse[:3, 3]
        fraction = (local - corner) / extent
        time = (pin.frame - settings.frame_start) / span
        out.append(
            PresetPin(
                labels.index(pin.control),
                float(np.clip(time, 0.0, 1.0)),
                tuple(float(v) for v in fraction),
                pin.weight,
            )
        )
    return tuple(out)


def preset_pins(lattice_object, preset: Preset) -> list[Pin]:
    """A preset's pins on this lattice: its controls, frames and box. PresetError
    for a pin whose control the lattice does not have."""
    settings = lattice_object.spacewarp
    labels = [item.label for item in settings.controls]
    matrix, corner, extent = _box(lattice_object)
    out = []
    for i, pin in enumerate(preset.pins):
        if pin.control >= len(labels):
            raise PresetError(
                f"preset field 'pins[{i}].control': index {pin.control}, but the lattice "
                f"has {len(labels)} controls"
            )
        local = corner + np.array(pin.target) * extent
        world = matrix[:3, :3] @ local + matrix[:3, 3]
        frame = round(_frame(settings, pin.time))
        out.append(
            Pin(labels[pin.control], frame, tuple(float(v) for v in world), None, pin.weight)
        )
    return out


def apply_preset(lattice_object, preset: Preset, context=None) -> None:
    """Deform the lattice object by the preset; keyed over its frame range when
    the preset is; its pins then stored and solved on top. Raises PresetError
    (nothing changed) on a resolution mismatch or a pin of a missing control."""
    data = lattice_object.data
    resolution = (data.points_u, data.points_v, data.points_w)
    if resolution != preset.resolution:
        raise PresetError(
            f"preset field 'resolution': the preset is {preset.resolution}, "
            f"the lattice '{lattice_object.name}' is {resolution}"
        )
    pins = preset_pins(lattice_object, preset)
    _apply_offsets(lattice_object, preset)
    if pins:
        store_pins(lattice_object.spacewarp, pins)
        solve_lattice(context or bpy.context, lattice_object)


def _apply_offsets(lattice_object, preset: Preset) -> None:
    data = lattice_object.data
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
