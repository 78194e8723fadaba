"""Warp presets on Blender lattice objects: saving a Spacewarp lattice's warp in
box fractions, and applying a preset to one (any size, any frame range)."""

from __future__ import annotations

import bpy

import numpy as np
from bpy_extras.anim_utils import action_get_channelbag_for_slot

from ...kernel.errors import InputError
from ...kernel.preset import MAX_KEYS, Preset, PresetPin, thinned_keys
from ..blender import compat
from ..blender.actions import enum_value
from .lattice_object import is_animated, kernel_lattice, lattices_at, write_points
from .pins import Pin, solve_lattice, store_pins, stored_pins

#: Blender keeps one key per this many frames (BEZT_BINARYSEARCH_THRESH):
#: closer keys would merge.
KEY_SPACING = 0.01


def _frame(settings: bpy.types.PropertyGroup, time: float) -> float:
    return settings.frame_start + time * (settings.frame_end - settings.frame_start)


def preset_of(context: bpy.types.Context, lattice_object: bpy.types.Object) -> Preset:
    """The warp of a Spacewarp lattice as a preset (keyed over normalised time
    when the lattice is animated)."""
    return keyed_preset(context, lattice_object)[0]


def keyed_preset(
    context: bpy.types.Context, lattice_object: bpy.types.Object
) -> tuple[Preset, str]:
    """The warp of a Spacewarp lattice as a preset, keyed at the normalised
    times of the lattice's own keys when it is animated (at most ``MAX_KEYS``
    of them, evenly spread), and a note saying how far a preset thinned that
    way is from the lattice ('' when it holds every key)."""
    settings = lattice_object.spacewarp
    frames = save_frames(lattice_object) if is_animated(lattice_object) else np.array([0.0])
    lattices = lattices_at(context, lattice_object, list(frames))
    note = ""
    if len(lattices) == 1:
        frames = np.array([settings.frame_start], float)
    elif len(lattices) > MAX_KEYS:
        points = np.array([lattice.points for lattice in lattices])
        kept, error = thinned_keys(frames, points, MAX_KEYS)
        note = (
            f"the lattice has {len(frames):,} keyed frames, more than a preset's "
            f"{MAX_KEYS:,}: saved {len(kept):,} of them, evenly spread; the warp between "
            f"them is linear, up to {error * 1000:.3g} mm from the lattice's at its keys"
        )
        frames, lattices = frames[kept], [lattices[i] for i in kept]
    span = max(settings.frame_end - settings.frame_start, 1)
    times = (frames - settings.frame_start) / span
    preset = Preset.from_lattices(
        lattices,
        times,
        settings.interpolation,
        settings.padding,
        settings.orientation,
        _preset_pins(lattice_object),
    )
    return preset, note


def save_frames(lattice_object: bpy.types.Object) -> np.ndarray:
    """Increasing frames (K,) an animated lattice is saved at: every frame where
    its object, data or shape keys are keyed, within the lattice's frame range
    (its ends added when keys lie beyond them); every frame of the range when
    nothing is keyed (drivers, hooks, a parent)."""
    settings = lattice_object.spacewarp
    start, end = float(settings.frame_start), float(settings.frame_end)
    keyed = _keyed_frames(lattice_object)
    if not len(keyed):
        return np.arange(start, end + 1.0)
    inside = keyed[(keyed >= start) & (keyed <= end)]
    ends = [start] * bool((keyed < start).any()) + [end] * bool((keyed > end).any())
    frames = np.unique(np.concatenate([inside, ends]))
    return frames if len(frames) else np.array([start])


def _keyed_frames(lattice_object: bpy.types.Object) -> np.ndarray:
    """Distinct frames (sorted) of every key in the actions of the lattice's
    object, data and shape keys (their assigned slots)."""
    owners = (lattice_object, lattice_object.data, lattice_object.data.shape_keys)
    out = [np.empty(0)]
    for owner in owners:
        adt = owner.animation_data if owner is not None else None
        bag = action_get_channelbag_for_slot(adt.action, adt.action_slot) if adt else None
        for fcurve in bag.fcurves if bag is not None else ():
            co = np.empty(2 * len(fcurve.keyframe_points), np.float32)
            fcurve.keyframe_points.foreach_get("co", co)
            out.append(co[0::2].astype(float))
    return np.unique(np.concatenate(out))


def _box(lattice_object: bpy.types.Object):
    """(local-to-world (4, 4), box corner (3,), box extent (3,)) of the rest box."""
    rest = kernel_lattice(lattice_object)
    return rest.matrix_world, rest.box_corner_local, rest.box_extent_local


def _preset_pins(lattice_object: bpy.types.Object) -> tuple[PresetPin, ...]:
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


def preset_pins(lattice_object: bpy.types.Object, preset: Preset) -> list[Pin]:
    """A preset's pins on this lattice: its controls, frames and box. InputError
    for a pin whose control the lattice does not have."""
    settings = lattice_object.spacewarp
    labels = [item.label for item in settings.controls]
    matrix, corner, extent = _box(lattice_object)
    out = []
    for i, pin in enumerate(preset.pins):
        if pin.control >= len(labels):
            raise InputError(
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


def apply_preset(
    lattice_object: bpy.types.Object, preset: Preset, context: bpy.types.Context | None = None
) -> None:
    """Deform the lattice object by the preset; keyed over its frame range when
    the preset is; its pins then stored and solved on top. Raises InputError
    (nothing changed) on a resolution mismatch or a pin of a missing control."""
    data = lattice_object.data
    resolution = (data.points_u, data.points_v, data.points_w)
    if resolution != preset.resolution:
        raise InputError(
            f"preset field 'resolution': the preset is {preset.resolution}, "
            f"the lattice '{lattice_object.name}' is {resolution}"
        )
    pins = preset_pins(lattice_object, preset)
    _apply_offsets(lattice_object, preset)
    if pins:
        store_pins(lattice_object.spacewarp, pins)
        solve_lattice(context or bpy.context, lattice_object)


def _apply_offsets(lattice_object: bpy.types.Object, preset: Preset) -> None:
    data = lattice_object.data
    rest = kernel_lattice(lattice_object)
    rest = rest.with_points(rest.rest_points)
    if not preset.animated:
        write_points(lattice_object, preset.applied(rest))
        return
    frames = np.array([_frame(lattice_object.spacewarp, t) for t in preset.times])
    _check_key_spacing(frames, preset.times)
    world = preset.key_points(rest)  # (K, l, m, n, 3)
    inverse = np.linalg.inv(np.array(lattice_object.matrix_world, dtype=float))
    local = world @ inverse[:3, :3].T + inverse[:3, 3]
    points = local.transpose(0, 3, 2, 1, 4).reshape(len(frames), -1, 3)  # u fastest
    key_points(data, frames, points)
    # As a key-by-key insert leaves it: the points hold the last key's values.
    write_points(lattice_object, preset.applied(rest, preset.times[-1]))


def _check_key_spacing(frames: np.ndarray, times: np.ndarray) -> None:
    """InputError where two of the preset's keys fall closer than
    ``KEY_SPACING`` frames on this range: Blender would merge them into one."""
    gaps = np.diff(frames.astype(np.float32))  # as Blender stores them
    close = np.flatnonzero(gaps < KEY_SPACING)
    if len(close):
        k = int(close[0])
        raise InputError(
            f"preset field 'keys': keys {k} and {k + 1} (times {times[k]:g} and "
            f"{times[k + 1]:g}) fall {gaps[k]:.3g} frames apart on frames {frames[0]:g} to "
            f"{frames[-1]:g}, and Blender keeps one key per {KEY_SPACING:g} frame; "
            f"{len(close)} pairs in all: give a longer frame range or a preset with fewer keys"
        )


def key_points(data: bpy.types.Lattice, frames: np.ndarray, points: np.ndarray) -> None:
    """Key the lattice data's point positions at ``frames`` (K,) to ``points``
    (K, N, 3), local space, all at once: one F-curve per point and axis, filled
    with ``foreach_set`` (replacing its keys), keyed as Blender's keyframe
    insert keys (the preferences' interpolation and handle type)."""
    bag = _lattice_channelbag(data)
    edit = bpy.context.preferences.edit
    k = len(frames)
    co = np.empty((k, 2), np.float32)
    co[:, 0] = frames
    interpolation = np.full(
        k, enum_value("interpolation", edit.keyframe_new_interpolation_type), np.int32
    )
    handle = np.full(k, enum_value("handle_left_type", edit.keyframe_new_handle_type), np.int32)
    for i in range(points.shape[1]):
        for axis in range(3):
            fcurve = compat.ensure_fcurve(bag, f"points[{i}].co_deform", axis)
            keys = fcurve.keyframe_points
            keys.clear()
            keys.add(k)
            co[:, 1] = points[:, i, axis]
            keys.foreach_set("co", co.ravel())
            keys.foreach_set("interpolation", interpolation)
            keys.foreach_set("handle_left_type", handle)
            keys.foreach_set("handle_right_type", handle)
            fcurve.update()  # handles from their types


def _lattice_channelbag(data: bpy.types.Lattice):
    """The channelbag of the lattice data's action and slot, made when missing."""
    adt = data.animation_data or data.animation_data_create()
    if adt.action is None:
        adt.action = bpy.data.actions.new(f"{data.name}Action")
    action = adt.action
    if adt.action_slot is None:
        slot = next((s for s in action.slots if s.target_id_type == data.id_type), None)
        adt.action_slot = slot or action.slots.new(data.id_type, data.name)
    return compat.ensure_channelbag(action, adt.action_slot)
