"""The few Blender API differences between the supported releases (4.5 LTS and
5.0), in one place. Everything else in Spacewarp uses the API both share.

- Channelbags: 5.0's ``bpy_extras.anim_utils`` has ``action_ensure_channelbag_for_slot``,
  4.5's does not (the layer / strip / channelbag calls below exist in both). Finding
  one is the same in both: ``bpy_extras.anim_utils.action_get_channelbag_for_slot``.
- F-curves: 5.0's channelbag ``fcurves.ensure(path, index, group_name)`` does
  not exist in 4.5, whose ``fcurves.new`` takes no group.
- Selection: a pose bone's selection lives on ``PoseBone.select`` in 5.0 and on
  its ``Bone.select`` in 4.5.
"""

from __future__ import annotations

import bpy

from bpy_extras import anim_utils

#: Whether pose bones carry their own selection state (Blender 5.0 and later).
POSE_BONE_SELECT = "select" in bpy.types.PoseBone.bl_rna.properties


def _ensure_channelbag(action: bpy.types.Action, slot: bpy.types.ActionSlot):
    """The channelbag of ``slot`` in ``action``, made with a layer and a keyframe
    strip when missing (what 5.0's ``action_ensure_channelbag_for_slot`` does)."""
    layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
    strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type="KEYFRAME")
    return strip.channelbag(slot, ensure=True)


#: ``ensure_channelbag(action, slot)``: Blender's own in 5.0, the same steps in 4.5.
ensure_channelbag = getattr(anim_utils, "action_ensure_channelbag_for_slot", _ensure_channelbag)


#: Whether channelbag F-curve collections have ``ensure`` (Blender 5.0 and later).
FCURVES_ENSURE = "ensure" in bpy.types.ActionChannelbagFCurves.bl_rna.functions


def ensure_fcurve(
    bag: bpy.types.ActionChannelbag, data_path: str, index: int, group_name: str = ""
) -> bpy.types.FCurve:
    """The F-curve of ``data_path[index]`` in channelbag ``bag``, made when missing
    (in the group ``group_name``, made when missing too)."""
    fcurve = bag.fcurves.find(data_path, index=index)
    if fcurve is not None:
        return fcurve
    if FCURVES_ENSURE:
        return bag.fcurves.ensure(data_path, index=index, group_name=group_name)
    fcurve = bag.fcurves.new(data_path, index=index)
    if group_name:
        group = next((g for g in bag.groups if g.name == group_name), None)
        fcurve.group = group or bag.groups.new(group_name)
    return fcurve


def is_bone_selected(pose_bone: bpy.types.PoseBone) -> bool:
    return pose_bone.select if POSE_BONE_SELECT else pose_bone.bone.select


def set_bone_selected(pose_bone: bpy.types.PoseBone, selected: bool) -> None:
    if POSE_BONE_SELECT:
        pose_bone.select = selected
    else:
        pose_bone.bone.select = selected
