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

``CaptureModel`` is the capture's use of the same model: the foot-skate risk
bones (IK targets and chain roots) posed over the captured frames from the
bones captured from their F-curves, where every constraint on their way is
one it poses exactly (above, plus Copy Location, Damped Track and the pose
space, and bones whose constraints act in local space on nothing that
changes), instead of stepping frames.

Spaces: armature (pose matrices) unless named; shapes (F, 4, 4).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import bpy

import mathutils
import numpy as np

from ...kernel.channels import (
    BoneRest,
    Channels,
    ParentTransform,
    basis_to_pose,
    compose_basis,
    parent_transform,
    pose_to_basis,
    rotation_path,
)
from ...kernel.constraints import (
    TRACK_AXES,
    blend,
    copy_location,
    copy_rotation,
    copy_scale,
    damped_track,
)
from ...kernel.rotation import affine_inverse
from ..blender.actions import channelbag, driven_paths
from ..blender.controls import TRANSFORM_CHANNELS
from .fcurves import SHEAR_COSINE, BoneRules, bone_bases, curve_channels


class Unmodeled(Exception):
    """A bone on the way moves in a way this model does not follow. Not an
    input error: ``_followers`` catches it to fall back to the rig's own
    evaluation, and it never reaches the user."""


_SPACES = {("WORLD", "WORLD"), ("LOCAL", "LOCAL")}


def _targets(con: bpy.types.Constraint) -> list[str]:
    """Names of the bones of its own armature a constraint reads."""
    if con.type == "ARMATURE":
        return [t.subtarget for t in con.targets if t.subtarget]
    subtarget = getattr(con, "subtarget", "")
    return [subtarget] if subtarget else []


def _check(con: bpy.types.Constraint | _Spaces, ob: bpy.types.Object) -> None:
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

    def __init__(self, ob: bpy.types.Object, arm: object, leaders: dict[str, np.ndarray]):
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

    def _still(self, pb: bpy.types.PoseBone) -> bool:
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

    def _transform(self, pb: bpy.types.PoseBone):
        bone = pb.bone
        rest = _bone_rest(bone)
        if bone.parent is None:
            return parent_transform(rest, None, None, self.frames)
        parent_rest = np.array(bone.parent.matrix_local, dtype=float)
        return parent_transform(rest, parent_rest, self.pose(bone.parent.name), self.frames)

    def _basis(self, pb: bpy.types.PoseBone) -> np.ndarray:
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

    def _armature(self, evaluated: bpy.types.Constraint, world: np.ndarray) -> np.ndarray:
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


#: Owner and target spaces the capture's model converts exactly.
_CAPTURE_SPACES = {("WORLD", "WORLD"), ("LOCAL", "LOCAL"), ("POSE", "POSE")}
#: Constraints whose result in local space depends on the owner's and the
#: targets' local matrices alone (a bone with only these, on targets that do
#: not change, has the same local matrix at every frame).
_LOCAL_TYPES = {
    "COPY_LOCATION",
    "COPY_ROTATION",
    "COPY_SCALE",
    "COPY_TRANSFORMS",
    "LIMIT_LOCATION",
    "LIMIT_ROTATION",
    "LIMIT_SCALE",
}
_TRACKS = (
    "TRACK_X",
    "TRACK_Y",
    "TRACK_Z",
    "TRACK_NEGATIVE_X",
    "TRACK_NEGATIVE_Y",
    "TRACK_NEGATIVE_Z",
)
assert len(_TRACKS) == len(TRACK_AXES)


def _plain_target(con: bpy.types.Constraint) -> bool:
    """Whether a constraint reads its bone target at the head, no B-Bone shape."""
    return getattr(con, "head_tail", 0.0) == 0.0 and not getattr(con, "use_bbone_shape", False)


def _check_capture(con: bpy.types.Constraint, ob: bpy.types.Object) -> None:
    """Raise ``Unmodeled`` unless the capture's model poses ``con`` exactly."""
    if con.type in ("COPY_LOCATION", "DAMPED_TRACK"):
        if getattr(con, "target", None) != ob or not con.subtarget or not _plain_target(con):
            raise Unmodeled(f"{con.name}: target")
        if con.type == "DAMPED_TRACK":
            return  # it works in world space whatever the spaces say
        if (con.owner_space, con.target_space) not in _CAPTURE_SPACES - {("LOCAL", "LOCAL")}:
            raise Unmodeled(f"{con.name}: spaces {con.owner_space}/{con.target_space}")
        axes = con.use_x and con.use_y and con.use_z
        if not axes or con.invert_x or con.invert_y or con.invert_z or con.use_offset:
            raise Unmodeled(f"{con.name}: Copy Location options")
        return
    if con.type != "ARMATURE" and (con.owner_space, con.target_space) == ("POSE", "POSE"):
        if not _plain_target(con):
            raise Unmodeled(f"{con.name}: target")
        # Checked as in world space: the pose space is converted the same way.
        con = _Spaces(con, "WORLD")
    _check(con, ob)


class _Spaces:
    """A constraint seen with other owner and target spaces (for ``_check``)."""

    def __init__(self, con: bpy.types.Constraint, space: str):
        self._con, self.owner_space, self.target_space = con, space, space

    def __getattr__(self, name: str):
        return getattr(self._con, name)


class CaptureModel(ChainModel):
    """Poses over the captured frames of bones whose constraints the F-curves
    and this model decide: ``ob`` the armature object, ``names`` the bones
    captured from their F-curves or held (n), ``pose`` (F, n, 4, 4) theirs,
    ``world`` (F, 4, 4) the (static) armature object's world matrices.

    Beyond ``ChainModel``: Copy Location (every axis, no offset) and Damped
    Track at the target's head, constraints in pose space, and a bone whose
    constraints all act in local space at influence 1 on bones whose local
    matrices never change (Rigify's heel roll and rock bones) keeps the local
    matrix it has now. Influences and Armature weights must keep their values
    at every frame (``BoneRules.steady``); a bone an IK constraint moves raises
    ``Unmodeled``, but an IK chain's root has its head (``ik_root``).
    """

    def __init__(
        self,
        ob: bpy.types.Object,
        names: Sequence[str],
        pose: np.ndarray,
        world: np.ndarray,
        depsgraph: bpy.types.Depsgraph,
        times: np.ndarray | None,
    ):
        arm = _Source(world, names, pose)
        super().__init__(ob, arm, {n: pose[:, j] for j, n in enumerate(names)})
        self.rules = BoneRules(ob)
        self.evaluated = ob.evaluated_get(depsgraph)
        self.times = times
        self._local: dict[str, np.ndarray | None] = {}

    @cached_property
    def ik_moved(self) -> set[str]:
        """Bones an IK constraint turns: its chain but the root. Without Use
        Tail Blender's chain starts at the owner's parent (``initialize_posetree``):
        all of it, one bone more, counts as turned."""
        out = set()
        for pb in self.ob.pose.bones:
            for con in pb.constraints:
                if con.type in ("IK", "SPLINE_IK") and con.enabled:
                    chain = [pb, *pb.parent_recursive]
                    tail = con.type == "IK" and con.use_tail
                    length = (con.chain_count or len(chain)) + (0 if tail else 1)
                    out.update(b.name for b in chain[:length][: -1 if tail else None])
        return out

    def pose(self, name: str) -> np.ndarray:
        if name not in self.leaders and (name in self.rules.in_ik_chain or name in self.ik_moved):
            raise Unmodeled(f"{name}: in an IK chain")
        return super().pose(name)

    def ik_root(self, name: str) -> np.ndarray:
        """(F, 4, 4) an IK chain root's pose before the IK solve: its head
        (translation) is the evaluated one, as the solver turns the chain about
        it (``where_is_ik_bone``); its axes are not."""
        if name in self.ik_moved or self.ob.pose.ik_solver != "LEGACY":
            raise Unmodeled(f"{name}: moved by IK")
        return self._posed(name)

    def _still(self, pb: bpy.types.PoseBone) -> bool:
        return super()._still(pb) and not self.rules.by_bone.get(pb.name)

    def _steady(self, pb: bpy.types.PoseBone, con: bpy.types.Constraint) -> None:
        """Raise ``Unmodeled`` unless the constraint's influence (and an
        Armature constraint's weights) keep their value at every frame, and
        nothing else of it is animated or driven."""
        escape = bpy.utils.escape_identifier
        prefix = f'.constraints["{escape(con.name)}"]'
        own = self.rules.by_bone.get(pb.name, {"fcurves": [], "drivers": []})
        rests = [rest for rest, _ in own["fcurves"]]
        bone = f'pose.bones["{escape(pb.name)}"]'
        rests += [d.data_path[len(bone) :] for d in own["drivers"]]
        for rest in rests:
            if not rest.startswith(prefix):
                continue
            steady_kind = rest == prefix + ".influence" or (
                con.type == "ARMATURE" and rest.endswith(".weight")
            )
            if not steady_kind or not self.rules.steady(bone + rest):
                raise Unmodeled(f"{con.name} of {pb.name}: {rest} changes")

    def _basis(self, pb: bpy.types.PoseBone) -> np.ndarray:
        if pb.name not in self.column and self._animated(pb.name):
            # A bone between them the F-curves decide alone (Rigify's hips).
            if self.rules.why_not_free(pb.name) is not None:
                raise Unmodeled(f"{pb.name}: animated, not captured")
            path = [lambda k: f'pose.bones["{bpy.utils.escape_identifier(pb.name)}"].{k}']
            values = curve_channels(lambda j: pb, self.rules.fcurves, path, self.times)
            return bone_bases(self.ob, [pb.name], values, [0])[:, 0]
        basis = super()._basis(pb)
        if pb.bone.use_connect:  # a connected bone's location moves nothing
            basis = basis.copy()
            basis[:, :3, 3] = 0.0
        return basis

    def _transform(self, pb: bpy.types.PoseBone):
        bone = pb.bone
        if bone.parent is not None and bone.inherit_scale not in ("FULL", "NONE_LEGACY"):
            if _sheared(self.pose(bone.parent.name)):
                raise Unmodeled(f"{pb.name}: a sheared parent")
        return super()._transform(pb)

    def _posed(self, name: str) -> np.ndarray:
        pb = self.ob.pose.bones[name]
        transform = self._transform(pb)
        local = self._local_matrix(name)
        if local is not None:
            return basis_to_pose(transform, np.broadcast_to(local, (self.frames, 4, 4)))
        start = basis_to_pose(transform, self._basis(pb))
        world = self.world @ start
        evaluated = self.evaluated.pose.bones[name].constraints
        for con, now in zip(pb.constraints, evaluated, strict=True):
            influence = float(now.influence)
            if not con.enabled:
                continue
            self._steady(pb, con)  # an influence 0 now must stay 0
            if influence <= 0.0:
                continue
            _check_capture(con, self.ob)
            world = blend(world, self._solved(con, now, world, transform), influence)
        pose = self.inverse_world @ world
        if pb.bone.use_connect and len(pb.constraints):
            pose[:, :3, 3] = start[:, :3, 3]  # constraints do not break a chain
        return pose

    def _solved(
        self,
        con: bpy.types.Constraint,
        now: bpy.types.Constraint,
        world: np.ndarray,
        transform: ParentTransform,
    ) -> np.ndarray:
        """(F, 4, 4) the owner's world matrices after one constraint at influence 1."""
        if con.type == "ARMATURE":
            return self._armature(now, world)
        target = self.world @ self.pose(con.subtarget)
        if con.type == "DAMPED_TRACK":
            return damped_track(world, target[:, :3, 3], _TRACKS.index(con.track_axis))
        space = con.owner_space
        if space == "LOCAL":
            target = self._target(con.subtarget, True)
            owner = pose_to_basis(transform, self.inverse_world @ world)
        elif space == "POSE":
            target, owner = self.inverse_world @ target, self.inverse_world @ world
        else:
            owner = world
        if con.type == "COPY_TRANSFORMS":
            result = target.copy()
        elif con.type == "COPY_LOCATION":
            result = copy_location(owner, target)
        elif con.type == "COPY_ROTATION":
            result = copy_rotation(owner, target)
        else:
            result = copy_scale(owner, target, con.use_make_uniform, con.power)
        if space == "LOCAL":
            return self.world @ basis_to_pose(transform, result)
        return self.world @ result if space == "POSE" else result

    def _local_matrix(self, name: str) -> np.ndarray | None:
        """(4, 4) the bone's local matrix after its constraints, where it is the
        same at every frame (read now from the evaluated rig), else None."""
        if name not in self._local:
            self._local[name] = None  # a loop of targets is not constant
            if self._constant_local(name):
                pb = self.evaluated.pose.bones[name]
                parent = pb.parent.matrix if pb.parent is not None else None
                self._local[name] = _local_of(self.ob, name, pb.matrix, parent)
        return self._local[name]

    def _constant_local(self, name: str) -> bool:
        pb = self.ob.pose.bones[name]
        if self.rules.by_bone.get(name) or not len(pb.constraints) or pb.bone.use_connect:
            return False
        return self._locally_constrained(pb) and name not in self.rules.in_ik_chain

    def _locally_constrained(self, pb: bpy.types.PoseBone) -> bool:
        """Whether every active constraint of the bone acts in local space at
        influence 1 on bones whose local matrices never change."""
        evaluated = self.evaluated.pose.bones[pb.name].constraints
        for con, now in zip(pb.constraints, evaluated, strict=True):
            if not con.enabled:
                continue
            try:
                self._steady(pb, con)
            except Unmodeled:
                return False
            if now.influence <= 0.0:
                continue
            if con.type not in _LOCAL_TYPES or now.influence != 1.0 or con.owner_space != "LOCAL":
                return False
            target = getattr(con, "target", None)
            if target is None and not hasattr(con, "subtarget"):
                continue  # a Limit constraint: no target
            if target != self.ob or not con.subtarget or con.target_space != "LOCAL":
                return False
            if not _plain_target(con) or not self._local_never_changes(con.subtarget):
                return False
        return True

    def _local_never_changes(self, name: str) -> bool:
        pb = self.ob.pose.bones.get(name)
        if pb is None or self.rules.by_bone.get(name) or name in self.rules.in_ik_chain:
            return False
        if not any(c.enabled for c in pb.constraints):
            return True
        return self._local_matrix(name) is not None


class _Source:
    """What ``ChainModel`` reads of captured samples: bones, poses and world."""

    def __init__(self, world: np.ndarray, names: Sequence[str], pose: np.ndarray):
        self.world, self.bones, self.pose = world, list(names), pose
        self.channels = {}


def _local_of(
    ob: bpy.types.Object,
    name: str,
    matrix: mathutils.Matrix,
    parent_matrix: mathutils.Matrix | None,
) -> np.ndarray:
    """(4, 4) a bone's local matrix (``matrix_basis`` after constraints) from its
    pose matrix and its parent's (None: no parent), as Blender's
    ``BKE_armature_mat_pose_to_bone``."""
    from ...kernel.channels import parent_transform

    bone = ob.data.bones[name]
    rest = _bone_rest(bone)
    if bone.parent is None:
        transform = parent_transform(rest, None, None, 1)
    else:
        parent_rest = np.array(bone.parent.matrix_local, dtype=float)
        transform = parent_transform(rest, parent_rest, np.array(parent_matrix)[None], 1)
    return pose_to_basis(transform, np.array(matrix, dtype=float)[None])[0]


def _sheared(pose: np.ndarray) -> bool:
    """Whether (F, 4, 4) matrices' axes are not perpendicular at some frame."""
    axes = pose[:, :3, :3]
    lengths = np.linalg.norm(axes, axis=-2)
    unit = axes / np.where(lengths > 0, lengths, 1.0)[:, None, :]
    gram = np.swapaxes(unit, -1, -2) @ unit
    return bool(np.abs(gram - np.eye(3) * gram).max() > SHEAR_COSINE)


def _bone_rest(bone: bpy.types.Bone) -> BoneRest:
    """The kernel's rest of one bone, its parent (if any) at index 0."""
    return BoneRest(
        np.array(bone.matrix_local, dtype=float),
        0 if bone.parent else -1,
        bone.use_inherit_rotation,
        bone.inherit_scale,
        bone.use_local_location,
    )
