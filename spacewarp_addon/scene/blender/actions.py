"""Slotted actions (Blender 4.5 and 5.0): finding and creating F-curves, and rewriting keys
in bulk while every key outside the written range stays exactly as it was."""

from __future__ import annotations

import re
from collections.abc import Sequence

import bpy

import numpy as np
from bpy_extras.anim_utils import action_get_channelbag_for_slot

from ...kernel.errors import InputError
from . import compat

#: Per-key attributes copied verbatim for the keys a rewrite keeps: (names,
#: foreach dtype, values per key).
_KEY_ATTRIBUTES = (
    (("co", "handle_left", "handle_right"), np.float32, 2),
    (("interpolation", "handle_left_type", "handle_right_type", "easing", "type"), np.int32, 1),
    (("back", "amplitude", "period"), np.float32, 1),
    (("select_control_point", "select_left_handle", "select_right_handle"), bool, 1),
)
_WIDTH = {name: width for names, _, width in _KEY_ATTRIBUTES for name in names}


def enum_value(attribute: str, identifier: str) -> int:
    """The integer ``foreach_set`` takes for a Keyframe enum item."""
    items = bpy.types.Keyframe.bl_rna.properties[attribute].enum_items
    return items[identifier].value


def enum_name(attribute: str, value: int) -> str:
    """The identifier of a Keyframe enum item from the integer ``foreach_get`` gives."""
    items = bpy.types.Keyframe.bl_rna.properties[attribute].enum_items
    return next(item.identifier for item in items if item.value == int(value))


def channelbag(ob: bpy.types.Object, create: bool) -> bpy.types.ActionChannelbag | None:
    """The channelbag of ``ob``'s active action and slot; with ``create``, an
    action, slot and channelbag are made when missing. None if there is none."""
    adt = ob.animation_data
    if adt is None or adt.action is None:
        if not create:
            return None
        adt = ob.animation_data_create()
        action = bpy.data.actions.new(f"{ob.name}Action")
        action["spacewarp_created"] = True  # a revert removes it again
        adt.action = action
    action = adt.action
    if adt.action_slot is None:
        if not create:
            return None
        slot = next((s for s in action.slots if s.target_id_type == ob.id_type), None)
        slot = slot or action.slots.new(ob.id_type, ob.name)
        adt.action_slot = slot
    if create:
        return compat.ensure_channelbag(action, adt.action_slot)
    return action_get_channelbag_for_slot(action, adt.action_slot)


def animated_bones(ob: bpy.types.Object) -> set[str]:
    """Names of the bones of armature ``ob`` that its active action or its NLA
    strips animate."""
    names = set()
    for action, slot in animation_sources(ob):
        bag = action_get_channelbag_for_slot(action, slot)
        for fcurve in bag.fcurves if bag else ():
            bone = path_bone(fcurve.data_path)
            if bone is not None:
                names.add(bone)
    return names


def animation_sources(ob: bpy.types.Object) -> list[tuple]:
    """(action, slot) of the object's active action and of each unmuted NLA strip."""
    adt = ob.animation_data
    if adt is None:
        return []
    out = [(adt.action, adt.action_slot)] if adt.action is not None else []
    for track in adt.nla_tracks:
        if track.mute:
            continue
        for strip in track.strips:
            if strip.action is not None and not strip.mute:
                out.append((strip.action, getattr(strip, "action_slot", None)))
    return out


def animation_span(ob: bpy.types.Object) -> tuple[float, float] | None:
    """(first, last) frame the object's active action and NLA strips cover, in
    scene frames; None when it has no animation."""
    adt = ob.animation_data
    if adt is None:
        return None
    spans = []
    if adt.action is not None:
        spans.append(tuple(adt.action.frame_range))
    for track in adt.nla_tracks:
        if not track.mute:
            spans.extend((s.frame_start, s.frame_end) for s in track.strips if not s.mute)
    if not spans:
        return None
    return min(a for a, _ in spans), max(b for _, b in spans)


_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')


def path_bone(data_path: str) -> str | None:
    """The bone a ``pose.bones["name"]...`` data path addresses, else None."""
    match = _BONE_PATH.match(data_path)
    return bpy.utils.unescape_identifier(match.group(1)) if match else None


def driven_paths(ob: bpy.types.Object) -> set[tuple[str, int]]:
    """(data_path, index) of every driven property of ``ob``."""
    adt = ob.animation_data
    if adt is None:
        return set()
    return {(d.data_path, d.array_index) for d in adt.drivers}


def read_keys(fcurve: bpy.types.FCurve) -> dict[str, np.ndarray]:
    """Every key of ``fcurve``, attribute by attribute as flat ``foreach_get``
    arrays, enough for ``write_keys`` to restore them exactly."""
    points = fcurve.keyframe_points
    keys = {}
    for names, dtype, width in _KEY_ATTRIBUTES:
        for name in names:
            keys[name] = np.empty(width * len(points), dtype=dtype)
            points.foreach_get(name, keys[name])
    return keys


class NonFiniteKeys(InputError):
    """Keys about to be written that are not finite numbers (NaN, infinite): the
    warp of the user's input is not a number there. Its own class because
    ``session._bake`` tells it apart: it says "Nothing baked" once the bake's
    transaction has put every action back."""


def same_keys(fcurve: bpy.types.FCurve, keys: dict[str, np.ndarray]) -> bool:
    """Whether ``fcurve`` holds exactly ``keys`` (as ``read_keys`` gives them),
    every attribute bit for bit; reads no more than it needs to tell."""
    points = fcurve.keyframe_points
    if len(points) != len(keys["interpolation"]):
        return False
    for name, values in keys.items():
        mine = np.empty_like(values)
        points.foreach_get(name, mine)
        if mine.tobytes() != values.tobytes():
            return False
    return True


def write_keys(
    fcurve: bpy.types.FCurve, keys: dict[str, np.ndarray], check_finite: bool = True
) -> None:
    """Replace every key of ``fcurve`` by ``keys`` as ``read_keys`` gives them;
    NonFiniteKeys (nothing written) for a position or handle that is not a
    finite number, unless ``check_finite`` is False (putting keys back as they were)."""
    if check_finite and not all(
        np.isfinite(keys[name]).all() for name in ("co", "handle_left", "handle_right")
    ):
        raise NonFiniteKeys(
            f"{fcurve.data_path}[{fcurve.array_index}]: the keys to write are not all "
            "finite numbers (NaN or infinite)"
        )
    points = fcurve.keyframe_points
    n = len(keys["interpolation"])
    points.clear()
    points.add(n)
    for name, values in keys.items():
        points.foreach_set(name, values)
    fcurve.update()


def rewrite_range(
    fcurve: bpy.types.FCurve,
    frames: np.ndarray,
    values: np.ndarray,
    first: float,
    last: float,
    handles: tuple[np.ndarray, np.ndarray] | None = None,
    handle_type: str = "AUTO_CLAMPED",
) -> None:
    """Replace every key of ``fcurve`` with first <= frame <= last by new BEZIER keys
    at ``frames`` (K,) with ``values`` (K,); ``handles`` gives their (K, 2) left
    and right handles (default: flat, a third of a frame out, recomputed by
    Blender for automatic handle types). Keys outside the range keep their
    values, handles, interpolation and types exactly."""
    points = fcurve.keyframe_points
    frames_old = np.empty(2 * len(points), dtype=np.float32)
    points.foreach_get("co", frames_old)
    frames_old = frames_old[0::2]
    keep = (frames_old < first - 1e-4) | (frames_old > last + 1e-4)
    k = len(frames)
    if handles is None:
        handles = (
            np.column_stack([frames - 1.0 / 3.0, values]),
            np.column_stack([frames + 1.0 / 3.0, values]),
        )
    new = {
        "co": np.column_stack([frames, values]).astype(np.float32).ravel(),
        "handle_left": np.asarray(handles[0], np.float32).ravel(),
        "handle_right": np.asarray(handles[1], np.float32).ravel(),
        "interpolation": np.full(k, enum_value("interpolation", "BEZIER"), np.int32),
        "handle_left_type": np.full(k, enum_value("handle_left_type", handle_type), np.int32),
        "handle_right_type": np.full(k, enum_value("handle_right_type", handle_type), np.int32),
        "easing": np.full(k, enum_value("easing", "AUTO"), np.int32),
        "type": np.full(k, enum_value("type", "KEYFRAME"), np.int32),
        "back": np.full(k, 1.70158, np.float32),
        "amplitude": np.full(k, 0.8, np.float32),
        "period": np.full(k, 4.1, np.float32),
        "select_control_point": np.zeros(k, bool),
        "select_left_handle": np.zeros(k, bool),
        "select_right_handle": np.zeros(k, bool),
    }
    order = np.argsort(np.concatenate([frames_old[keep], new["co"][0::2]]), kind="stable")
    if not keep.any() and (order == np.arange(k)).all():
        write_keys(fcurve, new)  # every old key replaced: nothing of them to read
        return
    old = read_keys(fcurve)
    merged = {}
    for name, values_old in old.items():
        width = _WIDTH[name]
        both = np.concatenate([values_old.reshape(-1, width)[keep], new[name].reshape(-1, width)])
        merged[name] = both[order].ravel()
    write_keys(fcurve, merged)


def evaluate(fcurve: bpy.types.FCurve, frames: Sequence[float] | np.ndarray) -> np.ndarray:
    """The F-curve's values (S,) at ``frames`` as Blender plays them, modifiers
    (Cycles) included. RNA has no batch evaluation: one call per frame."""
    return np.array([fcurve.evaluate(f) for f in np.asarray(frames, float)])


def sample(fcurve: bpy.types.FCurve, frames: Sequence[float] | np.ndarray) -> np.ndarray:
    """The F-curve's own values (S,) at ``frames``, its modifiers muted (they
    stay on top of whatever keys are written)."""
    muted = [m for m in fcurve.modifiers if not m.mute]
    for modifier in muted:
        modifier.mute = True
    try:
        return evaluate(fcurve, frames)
    finally:
        for modifier in muted:
            modifier.mute = False


def is_cyclic(fcurve: bpy.types.FCurve) -> bool:
    """Whether a Cycles modifier repeats the curve beyond its keys."""
    return cycles_modifier(fcurve) is not None


def cycles_modifier(fcurve: bpy.types.FCurve) -> bpy.types.FModifier | None:
    """The curve's first unmuted Cycles modifier, or None."""
    return next((m for m in fcurve.modifiers if m.type == "CYCLES" and not m.mute), None)


def repeats_plainly(fcurve: bpy.types.FCurve) -> bool:
    """Whether a Cycles modifier repeats the curve as it is (no offset): its
    first and last keys must then agree, or the motion jumps at the loop."""
    cycles = cycles_modifier(fcurve)
    return cycles is not None and "REPEAT_OFFSET" not in (cycles.mode_before, cycles.mode_after)


#: The settings of a Cycles modifier that ``copy_cycles`` carries over.
_CYCLES_SETTINGS = ("mode_before", "mode_after", "cycles_before", "cycles_after", "mute")


def copy_cycles(source: bpy.types.FCurve, target: bpy.types.FCurve) -> None:
    """Give ``target`` exactly the Cycles modifiers of ``source`` (none if it has none)."""
    for modifier in [m for m in target.modifiers if m.type == "CYCLES"]:
        target.modifiers.remove(modifier)
    for modifier in (m for m in source.modifiers if m.type == "CYCLES"):
        twin = target.modifiers.new("CYCLES")
        for name in _CYCLES_SETTINGS:
            setattr(twin, name, getattr(modifier, name))


def key_values(fcurve: bpy.types.FCurve) -> np.ndarray:
    """(K, 2) frame, value of every key."""
    flat = np.empty(2 * len(fcurve.keyframe_points), dtype=np.float32)
    fcurve.keyframe_points.foreach_get("co", flat)
    return flat.reshape(-1, 2).astype(float)
