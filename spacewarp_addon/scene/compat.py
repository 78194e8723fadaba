"""The few Blender API differences between the supported releases (4.5 LTS and
5.0), in one place. Everything else in Spacewarp uses the API both share.

- Channelbags: 5.0's ``bpy_extras.anim_utils`` has ``action_ensure_channelbag_for_slot``,
  4.5's does not (the layer / strip / channelbag calls below exist in both).
- Selection: a pose bone's selection lives on ``PoseBone.select`` in 5.0 and on
  its ``Bone.select`` in 4.5.
"""

from __future__ import annotations

import bpy

#: Whether pose bones carry their own selection state (Blender 5.0 and later).
POSE_BONE_SELECT = "select" in bpy.types.PoseBone.bl_rna.properties


def channelbag_for_slot(action, slot):
    """The channelbag of ``slot`` in ``action``'s strips, or None."""
    if action is None or slot is None:
        return None
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                return bag
    return None


def ensure_channelbag(action, slot):
    """The channelbag of ``slot`` in ``action``, made with a layer and a keyframe
    strip when missing (what 5.0's ``action_ensure_channelbag_for_slot`` does)."""
    layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
    strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type="KEYFRAME")
    return strip.channelbag(slot, ensure=True)


def assign_action(ob, action, slot) -> None:
    """Make ``action`` and its ``slot`` the object's active animation."""
    adt = ob.animation_data or ob.animation_data_create()
    adt.action = action
    adt.action_slot = slot


def is_bone_selected(pose_bone) -> bool:
    return pose_bone.select if POSE_BONE_SELECT else pose_bone.bone.select


def set_bone_selected(pose_bone, selected: bool) -> None:
    if POSE_BONE_SELECT:
        pose_bone.select = selected
    else:
        pose_bone.bone.select = selected
