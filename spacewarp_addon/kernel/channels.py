"""World and pose matrices to local transform channels and back (the paper's
"parent inverse" for FK controls), vectorized over frames.

Spaces: *world*; *armature* (pose space, the armature object's local space:
``pose = armature_world^-1 @ world``); *bone-local* (a bone's ``matrix_basis``,
the space of its location, rotation and scale channels). Shapes: (F, 4, 4) for
one bone or object over F frames.

The parent transform follows Blender's ``BKE_bone_parent_transform_calc_from_matrices``
for every inherit mode, with one simplification: where Blender removes shear from
a parent matrix ("stable" orthogonalization), a sheared parent is treated as if its
axes were already orthogonal. Animation parents are shear-free unless they carry
non-uniform scale under rotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotation import (
    affine_inverse,
    axis_angle_sequence,
    axis_angle_to_matrix,
    euler_sequence,
    euler_to_matrix,
    quaternion_sequence,
    quaternion_to_matrix,
)

INHERIT_SCALE_MODES = ("FULL", "FIX_SHEAR", "ALIGNED", "AVERAGE", "NONE", "NONE_LEGACY")
ROTATION_MODES = ("QUATERNION", "XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "AXIS_ANGLE")


@dataclass(frozen=True)
class BoneRest:
    """What Blender's parent transform needs of a bone.

    Attributes:
        matrix_local: (4, 4) rest matrix, armature space (``Bone.matrix_local``).
        parent: index of the parent in the same bone list, or -1 for none.
        inherit_rotation, inherit_scale, local_location: the bone's settings.
        offset: (4, 4) rest matrix in the parent's rest space (set by
            ``with_offsets``; computed on the fly when None).
    """

    matrix_local: np.ndarray
    parent: int = -1
    inherit_rotation: bool = True
    inherit_scale: str = "FULL"
    local_location: bool = True
    offset: np.ndarray | None = None


def with_offsets(bones: list[BoneRest]) -> list[BoneRest]:
    """The bones with their rest offsets from their parents precomputed."""
    from dataclasses import replace

    return [
        replace(b, offset=affine_inverse(bones[b.parent].matrix_local) @ b.matrix_local)
        if b.parent >= 0
        else b
        for b in bones
    ]


@dataclass(frozen=True)
class ParentTransform:
    """Blender's BoneParentTransform over F frames: pose = rotscale @ basis, with the
    translation through ``loc`` instead, then the columns scaled by ``post_scale``."""

    rotscale: np.ndarray  # (F, 4, 4)
    loc: np.ndarray  # (F, 4, 4)
    post_scale: np.ndarray  # (F, 3)


def _column_lengths(m: np.ndarray) -> np.ndarray:
    return np.linalg.norm(m[..., :3, :3], axis=-2)


def _normalized(m: np.ndarray) -> np.ndarray:
    out = m.copy()
    lengths = _column_lengths(m)
    out[..., :3, :3] /= np.where(lengths > 0, lengths, 1.0)[..., None, :]
    return out


def parent_transform(
    bone: BoneRest, parent_rest: np.ndarray | None, parent_pose: np.ndarray | None, frames: int
) -> ParentTransform:
    """The parent transform of ``bone`` for F frames.

    ``parent_rest`` is the parent's (4, 4) ``matrix_local``; ``parent_pose`` its
    (F, 4, 4) pose matrices, armature space. Both None for a root bone.
    """
    offset = None if bone.offset is None else bone.offset[None]
    t = parent_transforms(
        bone,
        bone.matrix_local[None],
        offset,
        None if parent_rest is None else np.asarray(parent_rest)[None],
        None if parent_pose is None else parent_pose[:, None],
        frames,
    )
    return ParentTransform(t.rotscale[:, 0], t.loc[:, 0], t.post_scale[:, 0])


def parent_transforms(flags, matrix_local, offset, parent_rest, parent_pose, frames):
    """Parent transforms of n bones that share ``flags`` (a BoneRest: inherit
    rotation, inherit scale, local location), as (F, n, ...) arrays.

    ``matrix_local`` (n, 4, 4) are the bones' rest matrices, ``offset`` (n, 4, 4)
    their rest in their parents' rest space (None: computed), ``parent_rest``
    (n, 4, 4) and ``parent_pose`` (F, n, 4, 4) their parents' (None for roots).
    """
    n = len(matrix_local)
    post_scale = np.ones((frames, n, 3))
    if parent_pose is None:
        rotscale = np.broadcast_to(matrix_local, (frames, n, 4, 4)).copy()
        loc = rotscale.copy()
        if not flags.local_location:
            loc[..., :3, :3] = np.eye(3)
        return ParentTransform(rotscale, loc, post_scale)

    if offset is None:
        offset = affine_inverse(parent_rest) @ matrix_local
    mode = flags.inherit_scale
    full = flags.inherit_rotation and mode == "FULL"
    if full:
        rotscale = parent_pose @ offset
    else:
        if flags.inherit_rotation:
            base = parent_pose.copy()
            if mode in ("NONE", "AVERAGE", "NONE_LEGACY"):
                base = _normalized(base)
            elif mode == "ALIGNED":
                post_scale = _column_lengths(base)
                base = _normalized(base)
        else:
            base = np.broadcast_to(parent_rest, (frames, n, 4, 4)).copy()
            if mode in ("FULL", "FIX_SHEAR"):
                base[..., :3, :3] *= _column_lengths(parent_pose)[..., None, :]
            elif mode == "ALIGNED":
                post_scale = _column_lengths(parent_pose)
        if mode == "AVERAGE":
            volume = np.abs(np.linalg.det(parent_pose[..., :3, :3]))
            base[..., :3, :3] *= np.cbrt(volume)[..., None, None]
        rotscale = base @ offset

    if not flags.local_location:
        loc = np.zeros((frames, n, 4, 4))
        loc[..., :3, :3] = parent_pose[..., :3, :3]
        loc[..., :3, 3] = (parent_pose @ offset[..., 3:])[..., :3, 0]
        loc[..., 3, 3] = 1.0
    elif not full:
        loc = parent_pose @ offset
    else:
        loc = rotscale
    return ParentTransform(rotscale, loc, post_scale)


def basis_to_pose(transform: ParentTransform, basis: np.ndarray) -> np.ndarray:
    """Pose matrices (..., 4, 4) from bone-local ``matrix_basis`` (..., 4, 4)."""
    pose = transform.rotscale @ basis
    pose[..., :3, 3] = (transform.loc @ basis[..., :, 3:])[..., :3, 0]
    pose[..., :3, :3] *= transform.post_scale[..., None, :]
    return pose


def _inverses(transform: ParentTransform):
    """Inverses of a parent transform's rotscale and loc (one when they agree)."""
    rotscale = affine_inverse(transform.rotscale)
    loc = None if transform.loc is transform.rotscale else affine_inverse(transform.loc)
    return rotscale, loc


def pose_to_basis(transform: ParentTransform, pose: np.ndarray, inverses=None) -> np.ndarray:
    """Bone-local ``matrix_basis`` (..., 4, 4) that gives pose matrices (..., 4, 4);
    ``inverses`` may give ``_inverses(transform)`` computed before."""
    inverse_rotscale, inverse_loc = inverses or _inverses(transform)
    basis = inverse_rotscale @ pose
    if inverse_loc is not None:  # the usual case shares one matrix
        basis[..., :3, 3] = (inverse_loc @ pose[..., :, 3:])[..., :3, 0]
    basis[..., :3, :3] /= transform.post_scale[..., None, :]
    return basis


def _flag_key(bone: BoneRest):
    return (bone.parent >= 0, bone.inherit_rotation, bone.inherit_scale, bone.local_location)


def _levels(bones: list[BoneRest], targeted: frozenset):
    """The moved bones level by level, grouped by inherit settings, with their
    stacked rest data: [(members, flags, parents, rest, offset, parent_rest)]."""
    # A bone's level counts only the moved bones above it: a bone whose parent
    # keeps its pose can go in the first batch, however deep it hangs.
    depth = np.zeros(len(bones), dtype=int)
    moved = np.zeros(len(bones), dtype=bool)
    for index, bone in enumerate(bones):
        p = bone.parent
        parent_moved = p >= 0 and moved[p]
        depth[index] = depth[p] + 1 if parent_moved else 0
        moved[index] = index in targeted or parent_moved
    plan = []
    for level in np.unique(depth[moved]):
        groups: dict = {}
        for index in np.flatnonzero(moved & (depth == level)):
            groups.setdefault(_flag_key(bones[index]), []).append(int(index))
        for members in groups.values():
            flags = bones[members[0]]
            parents = [bones[i].parent for i in members]
            rest = np.array([bones[i].matrix_local for i in members])
            offset = parent_rest = None
            if flags.parent >= 0:
                offsets = [bones[i].offset for i in members]
                offset = None if any(o is None for o in offsets) else np.array(offsets)
                parent_rest = np.array([bones[p].matrix_local for p in parents])
            plan.append((members, flags, parents, rest, offset, parent_rest, level == 0))
    return plan


def solve_chain(
    bones: list[BoneRest],
    old_pose: np.ndarray,
    targets: dict[int, np.ndarray],
    settle=None,
    cache: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """New pose and basis matrices of an armature's bones when some get new poses.

    ``bones`` lists the bones parents first; ``old_pose`` (F, B, 4, 4) is their
    captured pose, armature space; ``targets`` maps bone index to its new
    (F, 4, 4) pose. Bones without a target keep their own basis and follow their
    (possibly moved) parents. ``settle(indices, bases)`` may turn the bases
    (F, n, 4, 4) that targeted bones need into the ones they can have (locked
    channels); their children then follow the settled poses. Bones are solved a
    hierarchy level at a time, all bones of a level that share their inherit
    settings in one go. ``cache`` (a dict kept by the caller for the same bones)
    keeps that plan, the parent transforms of bones whose parents do not move and
    the bases of bones that only follow their parents, between calls with the
    same frames and old poses. Returns new poses and bases, both
    (F, B, 4, 4); the basis is NaN for bones that neither move nor hang below one
    that does.
    """
    frames = old_pose.shape[0]
    new_pose = old_pose.copy()
    basis = np.full_like(old_pose, np.nan)
    targeted_bones = frozenset(targets)
    cache = {} if cache is None else cache
    plan = cache.get(targeted_bones)
    if plan is None:
        plan = cache[targeted_bones] = _levels(bones, targeted_bones)
    for number, group in enumerate(plan):
        members, flags, parents, rest, offset, parent_rest, first = group
        targeted = np.array([i in targets for i in members])
        if first:
            # Parents that do not move: the same parent transform at every solve.
            key = (targeted_bones, "transform", number)
            if key not in cache:
                transform = _group_transform(
                    flags, rest, offset, parent_rest, old_pose, parents, frames
                )
                inverses = _inverses(_take(transform, targeted)) if targeted.any() else None
                cache[key] = (transform, inverses)
            new_t, inverses = cache[key]
        else:
            new_t = _group_transform(flags, rest, offset, parent_rest, new_pose, parents, frames)
            inverses = None
        group_basis = np.empty((frames, len(members), 4, 4))
        if targeted.any():
            chosen = [i for i in members if i in targets]
            sub = _take(new_t, targeted)
            wanted = pose_to_basis(sub, np.stack([targets[i] for i in chosen], axis=1), inverses)
            group_basis[:, targeted] = wanted if settle is None else settle(chosen, wanted)
        if (~targeted).any():
            key = (targeted_bones, "followers", number)
            if key not in cache:
                cache[key] = _follower_bases(group, targeted, old_pose, targets)
            group_basis[:, ~targeted] = cache[key]
        basis[:, members] = group_basis
        new_pose[:, members] = basis_to_pose(new_t, group_basis)
    return new_pose, basis


def _follower_bases(group, targeted, old_pose, targets) -> np.ndarray:
    """The captured bases (F, n, 4, 4) of a level group's bones that only follow
    their parents: the same at every solve with these frames."""
    members, flags, parents, rest, offset, parent_rest, _ = group
    frames = old_pose.shape[0]
    old_t = _group_transform(flags, rest, offset, parent_rest, old_pose, parents, frames)
    others = [i for i in members if i not in targets]
    return pose_to_basis(_take(old_t, ~targeted), old_pose[:, others])


def poses_from_bases(bones: list[BoneRest], poses: np.ndarray, indices, bases) -> np.ndarray:
    """Pose matrices (F, n, 4, 4), armature space, of the bones ``indices`` with
    bases (F, n, 4, 4), below their parents' poses in ``poses`` (F, B, 4, 4)."""
    frames = poses.shape[0]
    out = np.empty_like(bases)
    groups: dict = {}
    for j, i in enumerate(indices):
        groups.setdefault(_flag_key(bones[i]), []).append(j)
    for cols in groups.values():
        members = [indices[j] for j in cols]
        flags = bones[members[0]]
        rest = np.array([bones[i].matrix_local for i in members])
        offset = parent_rest = None
        parents = [bones[i].parent for i in members]
        if flags.parent >= 0:
            offsets = [bones[i].offset for i in members]
            offset = None if any(o is None for o in offsets) else np.array(offsets)
            parent_rest = np.array([bones[p].matrix_local for p in parents])
        transform = _group_transform(flags, rest, offset, parent_rest, poses, parents, frames)
        out[:, cols] = basis_to_pose(transform, bases[:, cols])
    return out


def _group_transform(flags, rest, offset, parent_rest, poses, parents, frames):
    if flags.parent >= 0:
        return parent_transforms(flags, rest, offset, parent_rest, poses[:, parents], frames)
    return parent_transforms(flags, rest, None, None, None, frames)


def _take(transform: ParentTransform, mask) -> ParentTransform:
    return ParentTransform(
        transform.rotscale[:, mask], transform.loc[:, mask], transform.post_scale[:, mask]
    )


# -- matrix_basis <-> channels ----------------------------------------------------------


#: The channel path of each rotation mode's rotation values.
ROTATION_PATHS = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}


def rotation_path(rotation_mode: str) -> str:
    """``rotation_quaternion``, ``rotation_axis_angle`` or ``rotation_euler``."""
    return ROTATION_PATHS.get(rotation_mode, "rotation_euler")


@dataclass
class Channels:
    """Transform channels over frames (and controls), in one rotation mode.

    Attributes:
        location: (..., 3). scale: (..., 3).
        rotation: (..., 4) quaternion (w, x, y, z) or axis-angle (angle, x, y, z),
            or (..., 3) Euler angles in radians, indexed by axis.
        rotation_mode: one of ``ROTATION_MODES``.

    Indexing selects along the leading axes of all three at once, as
    ``channels[frames]`` or ``channels[:, j]``; ``Channels.stack`` and
    ``Channels.concatenate`` join several of the same rotation mode.
    """

    location: np.ndarray
    rotation: np.ndarray
    scale: np.ndarray
    rotation_mode: str

    def __getitem__(self, index) -> Channels:
        if not isinstance(index, tuple):
            index = (index,)
        index = (*index, slice(None))  # never the components axis
        return Channels(
            self.location[index], self.rotation[index], self.scale[index], self.rotation_mode
        )

    def __len__(self) -> int:
        return len(self.location)

    def copy(self) -> Channels:
        return Channels(
            self.location.copy(), self.rotation.copy(), self.scale.copy(), self.rotation_mode
        )

    @property
    def rotation_path(self) -> str:
        return rotation_path(self.rotation_mode)

    def components(self) -> np.ndarray:
        """(..., 3 + width + 3) location, rotation and scale side by side."""
        return np.concatenate([self.location, self.rotation, self.scale], axis=-1)

    def component_names(self) -> list[tuple[str, int]]:
        """(channel path, index) of each column of ``components``."""
        names = [("location", i) for i in range(3)]
        names += [(self.rotation_path, i) for i in range(self.rotation.shape[-1])]
        return names + [("scale", i) for i in range(3)]

    @classmethod
    def stack(cls, many: list[Channels], axis: int = 1) -> Channels:
        """n channel sets (F, width) as one (F, n, width) (``axis`` 1)."""
        return cls._joined(np.stack, many, axis)

    @classmethod
    def concatenate(cls, many: list[Channels], axis: int = 0) -> Channels:
        """Channel sets joined along an existing leading axis."""
        return cls._joined(np.concatenate, many, axis)

    @classmethod
    def _joined(cls, join, many, axis) -> Channels:
        modes = {c.rotation_mode for c in many}
        if len(modes) != 1:
            raise ValueError(f"cannot join channels of rotation modes {sorted(modes)}")
        return cls(
            join([c.location for c in many], axis=axis),
            join([c.rotation for c in many], axis=axis),
            join([c.scale for c in many], axis=axis),
            many[0].rotation_mode,
        )


def keep_unwritable(wanted: Channels, original: Channels, writable: dict) -> Channels:
    """``wanted`` with every component that may not be written set back to
    ``original``. Channels are (..., width); ``writable`` maps each channel path
    to a (..., width) bool mask broadcast over the leading axes."""

    def pick(name, new, old):
        return np.where(writable[name], new, old)

    return Channels(
        pick("location", wanted.location, original.location),
        pick(wanted.rotation_path, wanted.rotation, original.rotation),
        pick("scale", wanted.scale, original.scale),
        wanted.rotation_mode,
    )


def shifted_onto(original: Channels, wanted: Channels, base: Channels) -> Channels:
    """The ``wanted`` channels written the way ``original`` was; all (..., width).

    ``base`` is what the same conversion gives for the unwarped motion. Location,
    scale and Euler angles move by the change from ``base`` to ``wanted``: the
    float32 round-off of the capture cancels out (an undeformed lattice changes no
    value at all) and every frame keeps the original's own turns of 360 degrees.
    Quaternions and axis-angles are the wanted rotation, continuous from frame to
    frame from the original's first frame (its hemisphere, its axis side), with
    the original's length (Blender normalizes them, and an interpolated original
    is slightly shorter between keys).
    """
    rotation = original.rotation + (wanted.rotation - base.rotation)
    mode = original.rotation_mode
    if mode == "QUATERNION":
        length = np.linalg.norm(original.rotation, axis=-1)
        rotation = wanted.rotation * length[..., None]
    elif mode == "AXIS_ANGLE":
        length = np.linalg.norm(original.rotation[..., 1:], axis=-1)
        rotation = np.concatenate(
            [wanted.rotation[..., :1], wanted.rotation[..., 1:] * length[..., None]], axis=-1
        )
    return Channels(
        original.location + (wanted.location - base.location),
        rotation,
        original.scale + (wanted.scale - base.scale),
        mode,
    )


def channel_tolerance(channel: str, index: int, location: float, rotation_degrees: float) -> float:
    """The value tolerance of one F-curve component of a transform channel.

    ``channel`` is the channel's name (``location``, ``rotation_euler``, ...; any
    other property takes ``location``, in its own units). Rotation components
    get what keeps the whole rotation within ``rotation_degrees`` for errors on
    every component at once: an Euler angle error e on each of three axes turns
    by at most about sqrt(3) e; a quaternion component changes by about a
    quarter of the angle per component, an axis-angle's angle by the angle
    itself (halved, for the same margin) and its axis by about a quarter.
    Scale is a factor: 1e-4 (0.01%).
    """
    angle = np.radians(rotation_degrees)
    if channel == "rotation_euler":
        return float(angle / np.sqrt(3.0))
    if channel == "rotation_quaternion":
        return float(angle / 4.0)
    if channel == "rotation_axis_angle":
        return float(angle / 2.0 if index == 0 else angle / 4.0)
    if channel == "scale":
        return SCALE_TOLERANCE
    return float(location)


#: Value tolerance of scale channels (a factor).
SCALE_TOLERANCE = 1e-4
#: The bake's default tolerances: scene units, and degrees of the whole rotation.
DEFAULT_LOCATION_TOLERANCE = 1e-3
DEFAULT_ROTATION_TOLERANCE = 0.1
#: A change of a channel component below this share of its tolerance is no change.
UNCHANGED_SHARE = 0.01
#: float32 relative precision: captured values are float32, so a change within a
#: few of its ulps is round-off, whatever the tolerance.
FLOAT32_EPSILON = float(np.finfo(np.float32).eps)


def default_tolerance(channel: str, index: int) -> float:
    """``channel_tolerance`` with the bake's default tolerances."""
    return channel_tolerance(channel, index, DEFAULT_LOCATION_TOLERANCE, DEFAULT_ROTATION_TOLERANCE)


def rotation_matrices(rotation: np.ndarray, rotation_mode: str) -> np.ndarray:
    """(F, 3, 3) rotation matrices of rotation channels in ``rotation_mode``."""
    if rotation_mode == "QUATERNION":
        return quaternion_to_matrix(rotation)
    if rotation_mode == "AXIS_ANGLE":
        return axis_angle_to_matrix(rotation)
    return euler_to_matrix(rotation, rotation_mode)


def compose_basis(channels: Channels) -> np.ndarray:
    """``matrix_basis`` (..., 4, 4) = T(location) @ R(rotation) @ S(scale), for
    channels shaped (..., width)."""
    lead = channels.location.shape[:-1]
    rotation = channels.rotation.reshape(-1, channels.rotation.shape[-1])
    basis = np.zeros((*lead, 4, 4))
    basis[..., :3, :3] = rotation_matrices(rotation, channels.rotation_mode).reshape(*lead, 3, 3)
    basis[..., :3, :3] *= channels.scale[..., None, :]
    basis[..., :3, 3] = channels.location
    basis[..., 3, 3] = 1.0
    return basis


def decompose_basis(basis: np.ndarray, rotation_mode: str, reference: np.ndarray) -> Channels:
    """Channels of ``matrix_basis`` (F, 4, 4), as Blender's ``mat4_to_loc_rot_size``.

    Rotations are continuous over the frames: frame 0 nearest ``reference`` (the
    control's own rotation channels there, (4,) or (3,)), each later frame
    nearest the one before (quaternion hemisphere, Euler branch, axis side).
    """
    many = decompose_many(basis[:, None], rotation_mode, np.asarray(reference, float)[None])
    return Channels(many.location[:, 0], many.rotation[:, 0], many.scale[:, 0], rotation_mode)


def decompose_many(basis: np.ndarray, rotation_mode: str, reference: np.ndarray) -> Channels:
    """``decompose_basis`` of n controls at once: bases (F, n, 4, 4), references
    (n, width) for the first frame, or (F, n, width) per frame (Euler only: the
    others take the first); channels shaped (F, n, width)."""
    f, n = basis.shape[:2]
    location = basis[..., :3, 3].copy()
    scale = _column_lengths(basis)
    negative = np.linalg.det(basis[..., :3, :3]) < 0
    scale[negative] *= -1.0
    safe = np.where(scale != 0, scale, 1.0)
    rotation = basis[..., :3, :3] / safe[..., None, :]
    rotation = _nearest_rotation_if_needed(rotation.reshape(-1, 3, 3)).reshape(f, n, 3, 3)
    reference = np.asarray(reference, dtype=float)
    start = reference[0] if reference.ndim == 3 else reference
    if rotation_mode == "QUATERNION":
        values = quaternion_sequence(rotation, start)
    elif rotation_mode == "AXIS_ANGLE":
        values = axis_angle_sequence(rotation, start)
    else:
        values = euler_sequence(rotation, rotation_mode, reference)
    return Channels(location, values, scale, rotation_mode)


def _nearest_rotation_if_needed(rotation: np.ndarray) -> np.ndarray:
    """Orthonormalize rotations that carry shear (conversions to Euler or
    quaternions go wrong on non-orthogonal input)."""
    error = np.abs(rotation @ rotation.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    # float32 captures are orthogonal to about 1e-7 only; real shear is far more.
    bad = error > 1e-5
    if bad.any():
        u, _, vt = np.linalg.svd(rotation[bad])
        rotation = rotation.copy()
        rotation[bad] = u @ vt
    return rotation
