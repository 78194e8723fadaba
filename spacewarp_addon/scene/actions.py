"""Blender 5 slotted actions: finding and creating F-curves, and rewriting keys
in bulk while every key outside the written range stays exactly as it was."""

from __future__ import annotations

import bpy

import numpy as np
from bpy_extras import anim_utils

#: Per-key attributes copied verbatim for the keys a rewrite keeps.
_VECTOR_ATTRIBUTES = ("co", "handle_left", "handle_right")
_ENUM_ATTRIBUTES = ("interpolation", "handle_left_type", "handle_right_type", "easing", "type")
_FLOAT_ATTRIBUTES = ("back", "amplitude", "period")
_BOOL_ATTRIBUTES = ("select_control_point", "select_left_handle", "select_right_handle")


def _enum_value(attribute: str, identifier: str) -> int:
    items = bpy.types.Keyframe.bl_rna.properties[attribute].enum_items
    return items[identifier].value


def channelbag(ob, create: bool):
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
        return anim_utils.action_ensure_channelbag_for_slot(action, adt.action_slot)
    return anim_utils.action_get_channelbag_for_slot(action, adt.action_slot)


def driven_paths(ob) -> set[tuple[str, int]]:
    """(data_path, index) of every driven property of ``ob``."""
    adt = ob.animation_data
    if adt is None:
        return set()
    return {(d.data_path, d.array_index) for d in adt.drivers}


def _read_keys(fcurve) -> dict[str, np.ndarray]:
    n = len(fcurve.keyframe_points)
    keys = {}
    for name in _VECTOR_ATTRIBUTES:
        keys[name] = np.empty(2 * n, dtype=np.float32)
        fcurve.keyframe_points.foreach_get(name, keys[name])
    for name in _ENUM_ATTRIBUTES:
        keys[name] = np.empty(n, dtype=np.int32)
        fcurve.keyframe_points.foreach_get(name, keys[name])
    for name in _FLOAT_ATTRIBUTES:
        keys[name] = np.empty(n, dtype=np.float32)
        fcurve.keyframe_points.foreach_get(name, keys[name])
    for name in _BOOL_ATTRIBUTES:
        keys[name] = np.empty(n, dtype=bool)
        fcurve.keyframe_points.foreach_get(name, keys[name])
    return keys


def _write_keys(fcurve, keys: dict[str, np.ndarray]) -> None:
    points = fcurve.keyframe_points
    n = len(keys["interpolation"])
    points.clear()
    points.add(n)
    for name, values in keys.items():
        points.foreach_set(name, values)
    fcurve.update()


def rewrite_range(
    fcurve,
    frames: np.ndarray,
    values: np.ndarray,
    first: float,
    last: float,
    handles: tuple[np.ndarray, np.ndarray] | None = None,
    handle_type: str = "AUTO_CLAMPED",
):
    """Replace every key of ``fcurve`` with first <= frame <= last by new BEZIER keys
    at ``frames`` (K,) with ``values`` (K,); ``handles`` gives their (K, 2) left
    and right handles (default: flat, a third of a frame out, recomputed by
    Blender for automatic handle types). Keys outside the range keep their
    values, handles, interpolation and types exactly."""
    old = _read_keys(fcurve)
    frames_old = old["co"][0::2]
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
        "interpolation": np.full(k, _enum_value("interpolation", "BEZIER"), np.int32),
        "handle_left_type": np.full(k, _enum_value("handle_left_type", handle_type), np.int32),
        "handle_right_type": np.full(k, _enum_value("handle_right_type", handle_type), np.int32),
        "easing": np.full(k, _enum_value("easing", "AUTO"), np.int32),
        "type": np.full(k, _enum_value("type", "KEYFRAME"), np.int32),
        "back": np.full(k, 1.70158, np.float32),
        "amplitude": np.full(k, 0.8, np.float32),
        "period": np.full(k, 4.1, np.float32),
        "select_control_point": np.zeros(k, bool),
        "select_left_handle": np.zeros(k, bool),
        "select_right_handle": np.zeros(k, bool),
    }
    merged = {}
    for name, values_old in old.items():
        width = 2 if name in _VECTOR_ATTRIBUTES else 1
        kept = values_old.reshape(-1, width)[keep]
        merged[name] = np.concatenate([kept, new[name].reshape(-1, width)]).ravel()
    order = np.argsort(merged["co"][0::2], kind="stable")
    for name, values_merged in merged.items():
        width = 2 if name in _VECTOR_ATTRIBUTES else 1
        merged[name] = values_merged.reshape(-1, width)[order].ravel()
    _write_keys(fcurve, merged)


def sample(fcurve, frames) -> np.ndarray:
    """The F-curve's own values (S,) at ``frames``, its modifiers muted (they
    stay on top of whatever keys are written)."""
    muted = [m for m in fcurve.modifiers if not m.mute]
    for modifier in muted:
        modifier.mute = True
    try:
        return np.array([fcurve.evaluate(f) for f in np.asarray(frames, float)])
    finally:
        for modifier in muted:
            modifier.mute = False


def key_values(fcurve) -> np.ndarray:
    """(K, 2) frame, value of every key."""
    flat = np.empty(2 * len(fcurve.keyframe_points), dtype=np.float32)
    fcurve.keyframe_points.foreach_get("co", flat)
    return flat.reshape(-1, 2).astype(float)
