"""Bones that constraints carry with the warped controls, modeled from the
warped controls' poses instead of evaluated again by Blender.

A Rigify head hangs from ``MCH-ROT-head`` (Copy Rotation and Copy Scale of the
torso) below a neck and spine whose MCH bones Copy Transforms half of the
chest; an FK arm from a shoulder that Copy Transforms its control. Given the
warped controls' new poses, every bone between them and a follower's parent
is posed as Blender would: below its (new) parent with its own source
channels, then through its constraints in order, each blended in by its
influence.

Modeled: Copy Transforms (Replace, at the target's head, no B-Bone shape),
Copy Rotation (every axis, Replace, none inverted) and Copy Scale (every
axis, no offset), on bone targets of the same armature, owner and target both
in world space or both in local space; the Armature constraint (matrix blend,
no envelopes, targets without B-Bone segments) of the same armature's bones;
each at the influence and weights it has now (driven ones as evaluated at the
current frame). Anything else raises
``Unmodeled``, and the bake's correction pass evaluates the rig as before; the
bake also checks the prediction on a few frames as Blender evaluates them.

Spaces: armature (pose matrices) unless named; shapes (F, 4, 4).
"""

from __future__ import annotations

import bpy

import numpy as np

from ...kernel.channels import (
    BoneRest,
    Channels,
    basis_to_pose,
    compose_basis,
    parent_transform,
    pose_to_basis,
    rotation_path,
)
from ...kernel.constraints import blend, copy_rotation, copy_scale
from ...kernel.rotation import affine_inverse
from ..blender.actions import channelbag, driven_paths
from ..blender.controls import TRANSFORM_CHANNELS


class Unmodeled(Exception):
    """A bone on the way moves in a way this model does not follow. Not an
    input error: ``_followers`` catches it to fall back to the rig's own
    evaluation, and it never reaches the user."""


_SPACES = {("WORLD", "WORLD"), ("LOCAL", "LOCAL")}


def _targets(con) -> list[str]:
    """Names of the bones of its own armature a constraint reads."""
    if con.type == "ARMATURE":
        return [t.subtarget for t in con.targets if t.subtarget]
    subtarget = getattr(con, "subtarget", "")
    return [subtarget] if subtarget else []


def _check(con, ob) -> None:
    """Raise ``Unmodeled`` unless ``con`` is one of the modeled constraints."""
    if con.type == "ARMATURE":
        if con.use_deform_preserve_volume or con.use_bone_envelopes:
            raise Unmodeled(f"{con.name}: Armature options")
        for t in con.targets:
            if t.weight > 0 and (t.target != ob or ob.data.bones[t.subtarget].bbone_segments > 1):
                raise Unmodeled(f"{con.name}: Armature target")
        return
    if getattr(con, "target", None) != ob or not con.subtarget:
        raise Unmodeled(f"{con.name}: target outside the armature")
    if (con.owner_space, con.target_space) not in _SPACES:
        raise Unmodeled(f"{con.name}: spaces {con.owner_space}/{con.target_space}")
    if con.type == "COPY_TRANSFORMS":
        plain = con.mix_mode == "REPLACE" and not con.remove_target_shear
        if not plain or con.head_tail != 0.0 or con.use_bbone_shape:
            raise Unmodeled(f"{con.name}: Copy Transforms options")
    elif con.type == "COPY_ROTATION":
        axes = con.use_x and con.use_y and con.use_z
        inverted = con.invert_x or con.invert_y or con.invert_z
        if not axes or inverted or con.mix_mode != "REPLACE" or con.use_offset:
            raise Unmodeled(f"{con.name}: Copy Rotation options")
    elif con.type == "COPY_SCALE":
        axes = con.use_x and con.use_y and con.use_z
        if not axes or con.use_offset or con.use_add:
            raise Unmodeled(f"{con.name}: Copy Scale options")
    else:
        raise Unmodeled(f"{con.name}: {con.type}")


class ChainModel:
    """New poses of an armature's bones below warped controls.

    ``ob`` the armature object; ``arm`` its captured source (ArmatureSamples);
    ``leaders`` bone name -> new pose (F, 4, 4) of the warped controls.
    """

    def __init__(self, ob, arm, leaders: dict[str, np.ndarray]):
        self.ob = ob
        self.arm = arm
        self.leaders = leaders
        self.frames = len(arm.world)
        self.world = arm.world
        self.inverse_world = affine_inverse(arm.world)
        self.column = {name: i for i, name in enumerate(arm.bones)}
        self.driven = {path for path, _ in driven_paths(ob)}
        self.evaluated = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
        self._poses: dict[str, np.ndarray] = {}
        self._moves: dict[str, bool] = {}

    def moves(self, name: str) -> bool:
        """Whether the bone's pose depends on a warped control."""
        if name in self.leaders:
            return True
        if name not in self._moves:
            self._moves[name] = False  # a cycle in constraints does not move it
            pb = self.ob.pose.bones[name]
            parent = pb.parent is not None and self.moves(pb.parent.name)
            targets = [t for c in pb.constraints if c.enabled for t in _targets(c)]
            self._moves[name] = parent or any(self.moves(t) for t in targets)
        return self._moves[name]

    def pose(self, name: str) -> np.ndarray:
        """(F, 4, 4) the bone's new pose, armature space."""
        if name in self.leaders:
            return self.leaders[name]
        if not self.moves(name):
            if name in self.column:
                return self.arm.pose[:, self.column[name]]
            if not self._still(self.ob.pose.bones[name]):
                raise Unmodeled(f"{name}: not captured")
            return np.broadcast_to(np.array(self.ob.pose.bones[name].matrix), (self.frames, 4, 4))
        if name not in self._poses:
            self._poses[name] = self._posed(name)
        return self._poses[name]

    def _still(self, pb) -> bool:
        """Whether a bone keeps one pose over any frames: no animated or driven
        channel, no constraint, nor any on its parents."""
        while pb is not None:
            if any(c.enabled and c.influence > 0 for c in pb.constraints):
                return False
            if self._animated(pb.name):
                return False
            pb = pb.parent
        return True

    def _animated(self, name: str) -> bool:
        prefix = f'pose.bones["{bpy.utils.escape_identifier(name)}"].'
        paths = {prefix + channel for channel in TRANSFORM_CHANNELS}
        bag = channelbag(self.ob, create=False)
        animated = bag is not None and any(fc.data_path in paths for fc in bag.fcurves)
        return animated or bool(paths & self.driven)

    def _transform(self, pb):
        bone = pb.bone
        rest = BoneRest(
            np.array(bone.matrix_local, dtype=float),
            0 if bone.parent else -1,
            bone.use_inherit_rotation,
            bone.inherit_scale,
            bone.use_local_location,
        )
        if bone.parent is None:
            return parent_transform(rest, None, None, self.frames)
        parent_rest = np.array(bone.parent.matrix_local, dtype=float)
        return parent_transform(rest, parent_rest, self.pose(bone.parent.name), self.frames)

    def _basis(self, pb) -> np.ndarray:
        """(F, 4, 4) the bone's own source ``matrix_basis``."""
        name = pb.name
        if name in self.column:
            c = self.column[name]
            mode = pb.rotation_mode
            channels = self.arm.channels
            return compose_basis(
                Channels(
                    channels["location"][:, c],
                    channels[rotation_path(mode)][:, c],
                    channels["scale"][:, c],
                    mode,
                )
            )
        if self._animated(name):
            raise Unmodeled(f"{name}: animated, not captured")
        return np.broadcast_to(np.array(pb.matrix_basis, dtype=float), (self.frames, 4, 4))

    def _posed(self, name: str) -> np.ndarray:
        pb = self.ob.pose.bones[name]
        transform = self._transform(pb)
        world = self.world @ basis_to_pose(transform, self._basis(pb))
        evaluated = self.evaluated.pose.bones[name].constraints
        for con, now in zip(pb.constraints, evaluated, strict=True):
            influence = float(now.influence)
            if not con.enabled or influence <= 0.0:
                continue
            _check(con, self.ob)
            if con.type == "ARMATURE":
                world = blend(world, self._armature(now, world), influence)
                continue
            local = con.owner_space == "LOCAL"
            target = self._target(con.subtarget, local)
            owner = pose_to_basis(transform, self.inverse_world @ world) if local else world
            if con.type == "COPY_TRANSFORMS":
                result = target.copy()
            elif con.type == "COPY_ROTATION":
                result = copy_rotation(owner, target)
            else:
                result = copy_scale(owner, target, con.use_make_uniform, con.power)
            if local:
                result = self.world @ basis_to_pose(transform, result)
            world = blend(world, result, influence)
        return self.inverse_world @ world

    def _armature(self, evaluated, world: np.ndarray) -> np.ndarray:
        """The Armature constraint (plain matrix blend, no envelopes): the owner
        carried by the weighted sum of its target bones' deformations, at their
        weights as evaluated now."""
        total, weight = np.zeros((self.frames, 4, 4)), 0.0
        for t in evaluated.targets:
            if t.weight <= 0:
                continue
            rest = np.array(self.ob.data.bones[t.subtarget].matrix_local, dtype=float)
            total += t.weight * (self.pose(t.subtarget) @ affine_inverse(rest))
            weight += t.weight
        if weight <= 0:
            return world
        return self.world @ (total / weight) @ self.inverse_world @ world

    def _target(self, name: str, local: bool) -> np.ndarray:
        """(F, 4, 4) a target bone's matrix in world space, or in its own local space."""
        pose = self.pose(name)
        if not local:
            return self.world @ pose
        return pose_to_basis(self._transform(self.ob.pose.bones[name]), pose)
