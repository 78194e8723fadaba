"""Selections to control records: which object, which bone, what may be written."""

from __future__ import annotations

import fnmatch
from collections.abc import Sequence
from dataclasses import dataclass

import bpy

import numpy as np

from ...kernel.channels import BoneRest
from ...kernel.errors import InputError
from ...kernel.messages import shown
from . import compat
from .actions import animated_bones, animation_sources, channelbag

#: A control's transform channels, in the order the bake writes them, and their
#: widths (components): the one table capture, bake and preview read.
CHANNEL_WIDTHS = {
    "location": 3,
    "rotation_quaternion": 4,
    "rotation_euler": 3,
    "rotation_axis_angle": 4,
    "scale": 3,
}
#: The transform channels' names alone, in that order.
TRANSFORM_CHANNELS = tuple(CHANNEL_WIDTHS)


@dataclass(frozen=True)
class ControlRef:
    """A warped control: an object, or one pose bone of an armature object."""

    object_name: str
    bone_name: str = ""

    @property
    def is_bone(self) -> bool:
        return bool(self.bone_name)

    @property
    def label(self) -> str:
        """``Armature:bone`` or ``Object``: how reports and scripts name it."""
        return f"{self.object_name}:{self.bone_name}" if self.bone_name else self.object_name

    @classmethod
    def parse(cls, label: str) -> ControlRef:
        """The control a label names. Names may hold ``:`` themselves (Maya and
        FBX namespaces, ``char:rig:mixamorig:Hips``): see ``split_object_name``."""
        name, bone = split_object_name(label)
        return cls(name, bone)

    def object(self) -> bpy.types.Object:
        ob = bpy.data.objects.get(self.object_name)
        if ob is None:
            raise InputError(f"control {self.label}: no object called '{self.object_name}'")
        return ob

    def pose_bone(self) -> bpy.types.PoseBone:
        ob = self.object()
        if ob.type != "ARMATURE" or ob.pose is None:
            raise InputError(f"control {self.label}: '{ob.name}' is not an armature")
        pb = ob.pose.bones.get(self.bone_name)
        if pb is None:
            raise InputError(f"control {self.label}: '{ob.name}' has no bone '{self.bone_name}'")
        return pb

    def transform_owner(self) -> bpy.types.PoseBone | bpy.types.Object:
        """The pose bone or object whose channels hold this control's transform."""
        return self.pose_bone() if self.is_bone else self.object()

    @property
    def data_path_prefix(self) -> str:
        """What comes before a channel name in the owner object's RNA paths:
        ``pose.bones["name"].`` for a bone, nothing for an object."""
        if not self.is_bone:
            return ""
        return f'pose.bones["{bpy.utils.escape_identifier(self.bone_name)}"].'

    @property
    def group_name(self) -> str:
        """The F-curve group its channels go in, as Blender's keying names it."""
        return self.bone_name or "Object Transforms"

    def transform_fcurves(self) -> list:
        """The F-curves of its transform channels in the owner's active action."""
        bag = channelbag(self.object(), create=False)
        if bag is None:
            return []
        prefix = self.data_path_prefix
        paths = {prefix + name for name in TRANSFORM_CHANNELS}
        return [fc for fc in bag.fcurves if fc.data_path in paths]

    def select(self, context: bpy.types.Context) -> None:
        """Select it: in Pose Mode its bone alone, else the bone or the object
        (made active in Object Mode)."""
        owner = self.transform_owner()
        ob = self.object()
        if not self.is_bone:
            ob.select_set(True)
            if context.mode == "OBJECT":
                context.view_layer.objects.active = ob
        elif context.mode == "POSE" and ob.mode == "POSE":
            for pb in ob.pose.bones:
                compat.set_bone_selected(pb, pb == owner)
        else:
            compat.set_bone_selected(owner, True)


def selected_controls(context: bpy.types.Context) -> list[ControlRef]:
    """The selected pose bones of every armature in pose mode, and the selected
    objects that are not in pose mode (and not lattices), armatures first."""
    refs: list[ControlRef] = []
    pose_objects = set()
    for pb in context.selected_pose_bones or ():
        refs.append(ControlRef(pb.id_data.name, pb.name))
        pose_objects.add(pb.id_data.name)
    for ob in context.selected_objects:
        if ob.name in pose_objects or ob.mode == "POSE" or ob.type == "LATTICE":
            continue
        refs.append(ControlRef(ob.name))
    return refs


def editable_problem(ob: bpy.types.Object) -> str | None:
    """Why the animation of ``ob`` cannot be written so that Blender plays what
    is written, or None: linked data, an action blended over the NLA (Add,
    Combine, partial influence) or edited in tweak mode, or an action slot that
    other objects play too (baking one would move the others)."""
    if ob.library is not None or not ob.is_editable:
        return f"'{ob.name}' is linked from a library and cannot be changed"
    adt = ob.animation_data
    if adt is None or adt.action is None:
        return None
    action = adt.action
    if action.library is not None or not action.is_editable:
        return f"the action '{action.name}' of '{ob.name}' is linked and cannot be changed"
    if adt.use_tweak_mode:
        return (
            f"'{ob.name}' is in NLA tweak mode (its action '{action.name}' plays through "
            "a strip's timing): exit tweak mode first"
        )
    if adt.action_blend_type != "REPLACE" or adt.action_influence < 1.0:
        return (
            f"the action '{action.name}' of '{ob.name}' is blended over its NLA strips "
            f"({adt.action_blend_type.title()}, influence {adt.action_influence:g}): keys "
            "written there would not give the warped motion; set its blending to Replace "
            "at full influence, or bake the NLA stack into one action first"
        )
    sharing = [
        other.name
        for other in bpy.data.objects
        if other != ob and (action, adt.action_slot) in animation_sources(other)
    ]
    if sharing:
        return (
            f"the action '{action.name}' of '{ob.name}' is also played by "
            f"{', '.join(sorted(sharing))}: baking would move them too; give '{ob.name}' "
            "its own copy first (Object > Relations > Make Single User > Object Animation)"
        )
    return None


def split_object_name(spec: str) -> tuple[str, str]:
    """(object name, the rest) of ``OBJECT`` or ``OBJECT:REST``: the whole spec
    if an object has that name, else the split at the last ``:`` whose left part
    is an existing object, else at the first ``:``."""
    objects = bpy.data.objects
    if spec in objects or ":" not in spec:
        return spec, ""
    cut = len(spec)
    while (cut := spec.rfind(":", 0, cut)) > 0:
        if spec[:cut] in objects:
            return spec[:cut], spec[cut + 1 :]
    name, _, rest = spec.partition(":")
    return name, rest


def resolve_control_specs(specs: Sequence[str]) -> list[ControlRef]:
    """Controls from specs ``ARMATURE:BONE_GLOB``, ``ARMATURE:@BONE_COLLECTION``
    or ``OBJECT``, without duplicates; InputError naming a spec that matches
    nothing."""
    refs: list[ControlRef] = []
    for spec in specs:
        name, pattern = split_object_name(spec)
        ob = bpy.data.objects.get(name)
        if ob is None:
            raise InputError(f"{shown(spec)}: no object called {shown(name)}")
        if not pattern:
            refs.append(ControlRef(ob.name))
            continue
        if ob.type != "ARMATURE":
            raise InputError(f"{shown(spec)}: {shown(name)} is not an armature")
        if pattern.startswith("@"):
            collection = ob.data.collections_all.get(pattern[1:])
            if collection is None:
                raise InputError(
                    f"{shown(spec)}: {shown(name)} has no bone collection {shown(pattern[1:])}"
                )
            bones = [b.name for b in collection.bones]
        else:
            bones = [b.name for b in ob.pose.bones if fnmatch.fnmatchcase(b.name, pattern)]
        if not bones:
            raise InputError(f"{shown(spec)}: no bone of {shown(name)} matches")
        refs.extend(ControlRef(ob.name, bone) for bone in bones)
    return list(dict.fromkeys(refs))


def default_controls(scene: bpy.types.Scene) -> list[ControlRef]:
    """Every animated armature's bones that move in world space: the animated
    bones with no animated ancestor (the root and IK controls)."""
    refs = []
    for ob in scene.objects:
        if ob.type != "ARMATURE":
            continue
        animated = animated_bones(ob)
        for pb in ob.pose.bones:
            if pb.name in animated and not any(p.name in animated for p in pb.parent_recursive):
                refs.append(ControlRef(ob.name, pb.name))
    return refs


def bones_by_armature(refs: Sequence[ControlRef]) -> dict[str, list[str]]:
    """Armature object name -> its bone controls' names, in ``refs`` order."""
    out: dict[str, list[str]] = {}
    for ref in refs:
        if ref.is_bone:
            out.setdefault(ref.object_name, []).append(ref.bone_name)
    return out


def object_controls(refs: Sequence[ControlRef]) -> list[str]:
    """The names of the object controls (not bones) among ``refs``, in order."""
    return [ref.object_name for ref in refs if not ref.is_bone]


def ordered(refs: list[ControlRef]) -> list[ControlRef]:
    """Controls without duplicates, grouped by object, every bone after its
    ancestors and every object after its parent (parents are processed first)."""
    unique = list(dict.fromkeys(refs))

    def depth(ref: ControlRef) -> tuple:
        ob = ref.object()
        object_depth = 0
        parent = ob.parent
        while parent is not None:
            object_depth += 1
            parent = parent.parent
        bone_depth = 0
        if ref.is_bone:
            bone = ob.data.bones[ref.bone_name]
            bone_depth = len(bone.parent_recursive)
        return (object_depth, ref.object_name, bone_depth)

    return sorted(unique, key=depth)


def bone_rests(ob: bpy.types.Object, names: Sequence[str]) -> list[BoneRest]:
    """The kernel's rest data (``BoneRest``) of armature ``ob``'s bones ``names``
    (armature space; parents as indices among ``names``, -1 for none), without
    their offsets from their parents."""
    bones = ob.data.bones
    index = {n: i for i, n in enumerate(names)}
    rests = []
    for name in names:
        bone = bones[name]
        parent = index.get(bone.parent.name, -1) if bone.parent else -1
        rests.append(
            BoneRest(
                np.array(bone.matrix_local, dtype=float),
                parent,
                bone.use_inherit_rotation,
                bone.inherit_scale,
                bone.use_local_location,
            )
        )
    return rests
