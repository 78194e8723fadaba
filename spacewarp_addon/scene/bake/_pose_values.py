"""The values of the transform channels no F-curve drives: what a bake's new
curves leave behind when they are removed again, and putting them back."""

from __future__ import annotations

import json
from collections.abc import Sequence

import bpy

from ..blender.actions import channelbag
from ..blender.controls import TRANSFORM_CHANNELS, ControlRef


def _transform_owners(ob: bpy.types.Object, names: Sequence[str] | None = None):
    """(RNA path prefix, owner) of the object and its pose bones; with ``names``
    (bone names, "" for the object itself), of those only."""
    if names is None or "" in names:
        yield "", ob
    if ob.type == "ARMATURE" and ob.pose is not None:
        for pb in ob.pose.bones:
            if names is None or pb.name in names:
                yield f'pose.bones["{bpy.utils.escape_identifier(pb.name)}"].', pb


def _keyed(ob: bpy.types.Object) -> set[tuple[str, int]]:
    """(data path, index) of every F-curve of ``ob``'s active action and slot."""
    bag = channelbag(ob, create=False)
    if bag is None:
        return set()
    return {(fc.data_path, fc.array_index) for fc in bag.fcurves}


def unkeyed_pose(ob: bpy.types.Object, names: Sequence[str] | None = None) -> dict[str, list]:
    """{data path: values, None where keyed} of the transform channels of ``ob``
    and its pose bones (with ``names``, of those bones only; "" names the
    object) that its active action has no F-curve for, as they stand now."""
    keyed = _keyed(ob)
    pose = {}
    for prefix, owner in _transform_owners(ob, names):
        for name in TRANSFORM_CHANNELS:
            path = prefix + name
            values = [
                None if (path, i) in keyed else float(v) for i, v in enumerate(getattr(owner, name))
            ]
            if any(v is not None for v in values):
                pose[path] = values
    return pose


def put_back_pose(ob: bpy.types.Object, pose: dict[str, list]) -> None:
    """Give the channels of ``pose`` (an ``unkeyed_pose``) that no F-curve of
    ``ob``'s active action drives now their recorded values. Bones since
    renamed or removed are left out."""
    keyed = _keyed(ob)
    for path, values in pose.items():
        try:
            current = ob.path_resolve(path)
        except ValueError:
            continue
        for i, value in enumerate(values):
            if value is not None and (path, i) not in keyed and i < len(current):
                current[i] = value


def pose_to_text(pose: dict) -> str:
    return json.dumps(pose, separators=(",", ":"))


def pose_from_text(text: str) -> dict:
    """The pose a ``pose_to_text`` string holds; empty for files baked before
    poses were kept."""
    return json.loads(text) if text else {}


def control_names(controls: Sequence[ControlRef] | None, ob: bpy.types.Object) -> set[str] | None:
    """The bone names ("" for the object) among ``controls`` (ControlRefs) that
    belong to ``ob``; None (every channel) when ``controls`` is None."""
    if controls is None:
        return None
    return {ref.bone_name for ref in controls if ref.object_name == ob.name}
