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

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import NamedTuple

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
    post_scale: np.ndarray | None  # (F, 3); None: all ones (no ALIGNED member)


def _column_lengths(m: np.ndarray) -> np.ndarray:
    axes = m[..., :3, :3]
    return np.sqrt(np.einsum("...ij,...ij->...j", axes, axes))


def parent_transform(
    bone: BoneRest, parent_rest: np.ndarray | None, parent_pose: np.ndarray | None, frames: int
) -> ParentTransform:
    """The parent transform of ``bone`` for F frames.

    ``parent_rest`` is the parent's (4, 4) ``matrix_local``; ``parent_pose`` its
    (F, 4, 4) pose matrices, armature space. Both None for a root bone.
    """
    if parent_pose is None:
        bones = [replace(bone, parent=-1, offset=None)]
        poses = np.zeros((frames, 1, 4, 4))  # not read: the bone is a root
    else:
        parent = BoneRest(np.asarray(parent_rest, dtype=float))
        bones = [parent, replace(bone, parent=0, offset=None)]
        poses = np.asarray(parent_pose, dtype=float)[:, None]
    group = BoneGroup.of(bones, [len(bones) - 1])
    t = group.transforms(poses, frames)
    post_scale = None if t.post_scale is None else t.post_scale[:, 0]
    return ParentTransform(t.rotscale[:, 0], t.loc[:, 0], post_scale)


#: Inherit scale modes that take the parent's axes without their lengths.
_NORMALIZING = ("NONE", "AVERAGE", "NONE_LEGACY", "ALIGNED")


@dataclass(frozen=True)
class BoneGroup:
    """Bones whose parent transforms are computed together, each with its own
    inherit settings (as masks), so that one hierarchy level is one batch.

    Attributes:
        members: (n,) bone indices. parents: (n,) their parents' (-1: root).
        offset: (n, 4, 4) rest in the parent's rest space (a root's: its rest).
        parent_rest: (n, 4, 4) the parents' rest (identity for roots).
        inherit, local_location, aligned, average: (n,) bool settings;
        normalized: inherits the parent's axes without their lengths;
        rest_scaled: no inherited rotation, but the parent's scale (FULL, FIX_SHEAR);
        full_local: inherits everything, its translation through ``rotscale``.
    """

    members: tuple
    parents: np.ndarray
    offset: np.ndarray
    parent_rest: np.ndarray
    inherit: np.ndarray
    normalized: np.ndarray
    rest_scaled: np.ndarray
    aligned: np.ndarray
    average: np.ndarray
    local_location: np.ndarray
    full_local: np.ndarray

    @classmethod
    def of(cls, bones: list[BoneRest], members: Sequence[int]) -> BoneGroup:
        """The group of ``members`` (indices into ``bones``, offsets precomputed)."""
        chosen = [bones[i] for i in members]
        parents = np.array([b.parent for b in chosen], dtype=int)
        eye = np.eye(4)
        parent_rest = np.array(
            [bones[b.parent].matrix_local if b.parent >= 0 else eye for b in chosen]
        )
        offset = np.array([
            b.matrix_local if b.parent < 0
            else b.offset if b.offset is not None
            else affine_inverse(bones[b.parent].matrix_local) @ b.matrix_local
            for b in chosen
        ])  # fmt: skip
        mode = np.array([b.inherit_scale for b in chosen])
        inherit = np.array([b.inherit_rotation for b in chosen], dtype=bool)
        local = np.array([b.local_location for b in chosen], dtype=bool)
        full = inherit & (mode == "FULL")
        return cls(
            tuple(int(i) for i in members),
            parents,
            offset,
            parent_rest,
            inherit,
            inherit & np.isin(mode, _NORMALIZING),
            ~inherit & np.isin(mode, ("FULL", "FIX_SHEAR")),
            mode == "ALIGNED",
            mode == "AVERAGE",
            local,
            full & local,
        )

    def __len__(self) -> int:
        return len(self.members)

    def parent_poses(self, poses: np.ndarray) -> np.ndarray:
        """(F, n, 4, 4) the members' parents' poses in ``poses`` (F, B, 4, 4),
        identity for roots."""
        rooted = self.parents >= 0
        if rooted.all():
            return poses[:, self.parents]
        out = np.broadcast_to(np.eye(4), (poses.shape[0], len(self), 4, 4)).copy()
        out[:, rooted] = poses[:, self.parents[rooted]]
        return out

    @functools.cached_property
    def _columns(self) -> dict:
        """Member columns by what their transform needs beyond the parent's pose."""
        where = np.flatnonzero
        return {
            "rest": where(~self.inherit),
            "scaled": where(self.normalized | self.rest_scaled | self.average),
            "aligned": where(self.aligned),
            "split": where(~self.full_local),
            "loose": where(~self.local_location),
        }

    def transforms(self, poses: np.ndarray, frames: int) -> ParentTransform:
        """The members' parent transforms (F, n, ...) below their parents' poses
        in ``poses`` (F, B, 4, 4), as Blender's ``BKE_bone_parent_transform_calc``
        per inherit mode; for a root the parent is the identity. Each mode's
        own work is done on its members only (most bones inherit FULL)."""
        parent_pose = self.parent_poses(poses)
        columns = self._columns
        base = parent_pose
        rest, scaled = columns["rest"], columns["scaled"]
        if rest.size or scaled.size:
            base = parent_pose.copy()
            base[:, rest] = self.parent_rest[rest]
        if scaled.size:
            parents = parent_pose[:, scaled]
            lengths = _column_lengths(parents)  # (F, k, 3)
            safe = np.where(lengths > 0, lengths, 1.0)
            factor = np.where(self.normalized[scaled, None], 1.0 / safe, 1.0)
            factor = np.where(self.rest_scaled[scaled, None], lengths, factor)
            average = self.average[scaled]
            if average.any():
                volume = np.cbrt(np.abs(np.linalg.det(parents[..., :3, :3])))
                factor = factor * np.where(average, volume, 1.0)[..., None]
            base[:, scaled, :3, :3] *= factor[..., None, :]
        rotscale = base @ self.offset
        post_scale = None
        aligned = columns["aligned"]
        if aligned.size:
            post_scale = np.ones((frames, len(self), 3))
            post_scale[:, aligned] = _column_lengths(parent_pose[:, aligned])
        split = columns["split"]
        if not split.size:
            return ParentTransform(rotscale, rotscale, post_scale)
        loc = rotscale.copy()
        loc[:, split] = parent_pose[:, split] @ self.offset[split]
        loose = columns["loose"]
        if loose.size:
            loc[:, loose, :3, :3] = parent_pose[:, loose, :3, :3]
        return ParentTransform(rotscale, loc, post_scale)

    def subset(self, mask: np.ndarray) -> BoneGroup:
        """The members where ``mask`` (n,) is True."""
        return BoneGroup(
            tuple(m for m, k in zip(self.members, mask, strict=True) if k),
            *(getattr(self, f.name)[mask] for f in fields(self)[1:]),
        )


def basis_to_pose(transform: ParentTransform, basis: np.ndarray) -> np.ndarray:
    """Pose matrices (..., 4, 4) from bone-local ``matrix_basis`` (..., 4, 4)."""
    pose = transform.rotscale @ basis
    if transform.loc is not transform.rotscale:
        pose[..., :3, 3] = (transform.loc @ basis[..., :, 3:])[..., :3, 0]
    if transform.post_scale is not None:
        pose[..., :3, :3] *= transform.post_scale[..., None, :]
    return pose


def _inverses(transform: ParentTransform):
    """Inverses of a parent transform's rotscale and loc (one when they agree)."""
    rotscale = affine_inverse(transform.rotscale)
    loc = None if transform.loc is transform.rotscale else affine_inverse(transform.loc)
    return rotscale, loc


def pose_to_basis(
    transform: ParentTransform, pose: np.ndarray, inverses: tuple | None = None
) -> np.ndarray:
    """Bone-local ``matrix_basis`` (..., 4, 4) that gives pose matrices (..., 4, 4);
    ``inverses`` may give ``_inverses(transform)`` computed before."""
    inverse_rotscale, inverse_loc = inverses or _inverses(transform)
    basis = inverse_rotscale @ pose
    if inverse_loc is not None:  # the usual case shares one matrix
        basis[..., :3, 3] = (inverse_loc @ pose[..., :, 3:])[..., :3, 0]
    if transform.post_scale is not None:
        basis[..., :3, :3] /= transform.post_scale[..., None, :]
    return basis


@dataclass(frozen=True)
class _Level:
    """One batch of ``solve_chain``: bones whose parents' new poses are known
    before it.

    Attributes:
        group: its bones. still: no member's parent moves (the same transforms
            at every solve). targeted: (n,) which members have targets;
            columns: their columns in the stacked targets. moving: (m,) the
            members whose poses the batch gives (not known before it).
    """

    group: BoneGroup
    still: bool
    targeted: np.ndarray
    columns: np.ndarray
    moving: np.ndarray


@dataclass(frozen=True)
class _Riders:
    """Bones that only follow their parents through full inheritance (rotation,
    scale and local location): each one's pose is its anchor's (the nearest
    ancestor that is not such a bone) times a constant, the captured
    ``inverse(anchor pose) @ pose``, so it needs no batch of its own and its
    children wait only for the anchor.

    Attributes:
        members: (r,) bone indices. anchors: (r,) their anchors.
    """

    members: np.ndarray
    anchors: np.ndarray


#: Where ``_levels`` says after which batch a bone's pose is known: for a bone
#: the chain does not move (it keeps its captured pose, no batch reads it).
_UNMOVED = -2
#: ... for a bone whose pose is known before the first batch (it reaches its
#: target exactly); riders of such a bone move before the first batch too.
_BEFORE_BATCHES = -1


@dataclass(frozen=True)
class _ChainPlan:
    """The batches of ``solve_chain``, per batch number (``_BEFORE_BATCHES``:
    before the first) the riders whose anchors' poses it gives, and the bones
    it gives no basis."""

    levels: list[_Level]
    riders: dict[int, _Riders]
    no_basis: np.ndarray  # unmoved bones; where only some poses are asked for, riders too


class _BatchKey(NamedTuple):
    """Which batch a moved bone joins: its depth below the first moved
    ancestor, and whether its parent does not move (a still batch)."""

    depth: int
    still: bool


def _rides(bone: BoneRest) -> bool:
    return bone.inherit_rotation and bone.inherit_scale == "FULL" and bone.local_location


def _batches(bones: list[BoneRest], targeted: set, exact: frozenset):
    """(known, batch, anchor): per bone (B,) the depth after which its pose is
    known (``_UNMOVED``, ``_BEFORE_BATCHES`` or a depth); the ``_BatchKey`` of
    every bone a batch solves; each rider's anchor."""
    # A bone's pose is known after its batch, or before any for a targeted bone
    # that reaches its target exactly: its children need not wait for it.
    known = np.full(len(bones), _UNMOVED)
    batch: dict[int, _BatchKey] = {}
    anchor: dict[int, int] = {}  # rider -> its anchor
    for index, bone in enumerate(bones):
        p = bone.parent
        parent_known = known[p] if p >= 0 else _UNMOVED
        if index not in targeted and parent_known == _UNMOVED:
            continue
        if index not in targeted and _rides(bone):
            known[index] = parent_known
            anchor[index] = anchor.get(p, p)
            continue
        depth = parent_known + 1 if parent_known >= 0 else 0
        batch[index] = _BatchKey(depth, parent_known == _UNMOVED)
        known[index] = _BEFORE_BATCHES if index in exact else depth
    return known, batch, anchor


def _levels(
    bones: list[BoneRest], order: tuple, exact: frozenset, poses_of: frozenset | None
) -> _ChainPlan:
    """The moved bones in batches, parents' batches first, for targets on the
    bones ``order`` (in the order of the stacked targets); poses are kept for
    the bones ``poses_of`` (None: all) and those the chain reads."""
    targeted = set(order)
    known, batch, anchor = _batches(bones, targeted, exact)
    # The poses to keep: those the batches read (their parents'), and those
    # asked for; a rider's pose needs its anchor's. Unasked, riders get no bases.
    no_basis = known == _UNMOVED
    if poses_of is not None:
        no_basis[list(anchor)] = True
    needed = {bones[i].parent for i in batch}
    needed |= set(range(len(bones))) if poses_of is None else set(poses_of)
    anchor = {r: a for r, a in anchor.items() if r in needed}
    needed |= set(anchor.values())
    column = {b: c for c, b in enumerate(order)}
    keys = sorted(set(batch.values()), key=lambda k: (k.depth, not k.still))
    plan = []
    for key in keys:
        members = [i for i, k in batch.items() if k == key]
        plan.append(
            _Level(
                BoneGroup.of(bones, members),
                key.still,
                np.array([i in targeted for i in members], dtype=bool),
                np.array([column[i] for i in members if i in targeted], dtype=int),
                np.array(
                    [j for j, i in enumerate(members) if i not in exact and i in needed], dtype=int
                ),
            )
        )
    # Riders move after the batch that gives their anchor's pose.
    number = {i: keys.index(k) if known[i] >= 0 else _BEFORE_BATCHES for i, k in batch.items()}
    return _ChainPlan(plan, _riders_by_batch(anchor, number), np.flatnonzero(no_basis))


def _riders_by_batch(anchor: dict[int, int], number: dict[int, int]) -> dict[int, _Riders]:
    """The riders (rider -> anchor) by the number of the batch that gives
    their anchor's pose (``number``: bone -> batch number)."""
    pairs_by_batch: dict[int, list] = {}
    for rider, a in anchor.items():
        pairs_by_batch.setdefault(number[a], []).append((rider, a))
    return {
        n: _Riders(np.array([r for r, _ in pairs]), np.array([a for _, a in pairs]))
        for n, pairs in pairs_by_batch.items()
    }


class ChainTargets(NamedTuple):
    """New poses for some bones of a chain, armature space.

    Attributes:
        bones: (k,) bone indices, in the order of ``poses``.
        poses: (F, k, 4, 4) their new poses; None where ``bones`` is empty.
    """

    bones: tuple[int, ...]
    poses: np.ndarray | None

    @classmethod
    def of(cls, by_bone: dict[int, np.ndarray]) -> ChainTargets:
        """The targets of a dict {bone index: (F, 4, 4) new pose}."""
        order = tuple(by_bone)
        return cls(order, np.stack([by_bone[b] for b in order], axis=1) if order else None)

    @classmethod
    def stacked(cls, bones: Sequence[int], poses: np.ndarray) -> ChainTargets:
        """The targets of bone indices (k,) and their poses (F, k, 4, 4)."""
        return cls(tuple(int(b) for b in bones), poses)


#: ``settle(bones, bases)``: the bases (F, n, 4, 4) that targeted bones
#: ``bones`` (n,) can have, from the ones they need to reach their targets.
Settle = Callable[[list, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Settling:
    """How targeted bones that may not reach their targets settle in the chain.

    Attributes:
        settle: turns the bases that targeted bones need into the ones they can
            have (locked channels); their children then follow the settled poses.
        bones: the targeted bones ``settle`` may change (None: all of them); the
            others reach their targets, so their children need not wait for them.
    """

    settle: Settle
    bones: frozenset | None = None

    def exact(self, targeted: tuple) -> frozenset:
        """The bones of ``targeted`` that reach their targets exactly."""
        return frozenset(targeted) - (frozenset(targeted) if self.bones is None else self.bones)


class _PlanKey(NamedTuple):
    """What a ``_ChainPlan`` is made for: the targeted bones in the order of
    the stacked targets, those that reach them exactly, the poses asked for."""

    order: tuple
    exact: frozenset
    poses_of: frozenset | None


@dataclass
class _Captured:
    """What one plan keeps that depends on the captured poses only, by batch
    number: the still batches' parent transforms (with the inverses of their
    targeted members'), the bases of batch members that only follow their
    parents, the riders' poses in their anchors'; the riders' own bases
    (members, (F, r, 4, 4)) where all poses are asked for."""

    transforms: dict[int, tuple] = field(default_factory=dict)
    followers: dict[int, np.ndarray] = field(default_factory=dict)
    carried: dict[int, np.ndarray] = field(default_factory=dict)
    rider_bases: tuple | None = None


class ChainCache:
    """What ``solve_chain`` keeps between calls for one armature's bones (the
    same ``bones`` list) and one captured pose (the same ``old_pose``): a
    caller that changes either makes a new cache.

    Key: the plan, ``_PlanKey`` (targeted bones in order, those reached
    exactly, the poses asked for). Per plan it keeps the batches themselves and
    what depends on the captured poses only (``_Captured``). Eviction: none;
    a caller asks for a handful of plans (the warp solver: two per armature,
    with and without the achieved poses), each the size of the captured pose,
    and drops the whole cache with the frames it was for.
    """

    def __init__(self):
        self._plans: dict[_PlanKey, tuple[_ChainPlan, _Captured]] = {}

    def __len__(self) -> int:
        return len(self._plans)

    def plan(self, bones: list[BoneRest], key: _PlanKey) -> tuple[_ChainPlan, _Captured]:
        """The plan of ``key`` for ``bones`` and what it keeps, made on first use."""
        entry = self._plans.get(key)
        if entry is None:
            entry = self._plans[key] = (_levels(bones, *key), _Captured())
        return entry


def solve_chain(
    bones: list[BoneRest],
    old_pose: np.ndarray,
    targets: ChainTargets,
    settling: Settling | None = None,
    cache: ChainCache | None = None,
    poses_of: frozenset | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """New pose and basis matrices of an armature's bones when some get new poses.

    ``bones`` lists the bones parents first (offsets from ``with_offsets``);
    ``old_pose`` (F, B, 4, 4) is their captured pose, armature space. Bones
    without a target keep their own basis and follow their (possibly moved)
    parents. With ``settling``, targeted bones may settle for the bases they
    can have (see ``Settling``); without, all reach their targets. Bones are
    solved in batches, all bones whose parents' poses are known in one go,
    whatever their inherit settings. ``cache`` keeps the batches and what
    depends on the captured poses only between calls (see ``ChainCache``).
    Returns new poses and bases, both (F, B, 4, 4); the basis is NaN for bones
    that neither move nor hang below one that does. With ``poses_of`` (bone
    indices) only those bones' new poses, and the ones the chain itself reads,
    are computed (the others keep their old poses), and bones that only ride
    on their parents get no basis (NaN).
    """
    order, stacked = targets
    exact = frozenset(order) if settling is None else settling.exact(order)
    cache = ChainCache() if cache is None else cache
    plan, captured = cache.plan(bones, _PlanKey(order, exact, poses_of))
    new_pose = old_pose.copy()
    basis = np.empty_like(old_pose)  # every moved bone's is set below
    basis[:, plan.no_basis] = np.nan
    if exact:
        columns = [c for c, b in enumerate(order) if b in exact]
        new_pose[:, [order[c] for c in columns]] = stacked[:, columns]
    settle = None if settling is None else settling.settle
    _move_riders(plan, _BEFORE_BATCHES, new_pose, old_pose, captured)
    for number, level in enumerate(plan.levels):
        new_t, inverses = _level_transform(level, number, old_pose, new_pose, captured)
        group_basis = _level_bases(
            level, number, new_t, inverses, stacked, settle, old_pose, captured
        )
        members = list(level.group.members)
        basis[:, members] = group_basis
        if len(level.moving) == len(members):
            new_pose[:, members] = basis_to_pose(new_t, group_basis)
        elif len(level.moving):
            chosen = [members[j] for j in level.moving]
            moving_t = _take(new_t, level.moving)
            new_pose[:, chosen] = basis_to_pose(moving_t, group_basis[:, level.moving])
        _move_riders(plan, number, new_pose, old_pose, captured)
    if plan.riders and poses_of is None:  # all poses asked for: riders get bases too
        if captured.rider_bases is None:
            members = np.concatenate([r.members for r in plan.riders.values()])
            bases = _follower_bases(BoneGroup.of(bones, members), None, old_pose)
            captured.rider_bases = (members, bases)
        members, bases = captured.rider_bases
        basis[:, members] = bases
    return new_pose, basis


def _level_transform(
    level: _Level, number: int, old_pose: np.ndarray, new_pose: np.ndarray, captured: _Captured
):
    """The parent transforms of batch ``number``'s members below their parents'
    new poses, and the inverses of its targeted members' (None: not known)."""
    group = level.group
    frames = old_pose.shape[0]
    if not level.still:
        return group.transforms(new_pose, frames), None
    # Parents that do not move: the same parent transform at every solve.
    if number not in captured.transforms:
        transform = group.transforms(old_pose, frames)
        inverses = _inverses(_take(transform, level.targeted)) if len(level.columns) else None
        captured.transforms[number] = (transform, inverses)
    return captured.transforms[number]


def _level_bases(
    level: _Level,
    number: int,
    new_t: np.ndarray,
    inverses: np.ndarray | None,
    stacked: np.ndarray,
    settle: Callable[..., np.ndarray] | None,
    old_pose: np.ndarray,
    captured: _Captured,
):
    """The bases (F, n, 4, 4) of batch ``number``'s members: the targeted ones'
    to reach their targets (settled), the others' captured ones."""
    members, targeted = list(level.group.members), level.targeted
    if targeted.all():
        group_basis = pose_to_basis(new_t, stacked[:, level.columns], inverses)
        return group_basis if settle is None else settle(members, group_basis)
    group_basis = np.empty((old_pose.shape[0], len(members), 4, 4))
    if len(level.columns):
        chosen = [i for i, t in zip(members, targeted, strict=True) if t]
        sub = _take(new_t, targeted)
        wanted = pose_to_basis(sub, stacked[:, level.columns], inverses)
        group_basis[:, targeted] = wanted if settle is None else settle(chosen, wanted)
    if number not in captured.followers:
        captured.followers[number] = _follower_bases(level.group, targeted, old_pose)
    group_basis[:, ~targeted] = captured.followers[number]
    return group_basis


def _move_riders(
    plan: _ChainPlan, number: int, new_pose: np.ndarray, old_pose: np.ndarray, captured: _Captured
) -> None:
    """Give the riders of batch ``number`` their poses (in ``new_pose``)."""
    riders = plan.riders.get(number)
    if riders is None:
        return
    carried = captured.carried.get(number)
    if carried is None:
        # (F, r, 4, 4) each rider's captured pose in its anchor's.
        carried = affine_inverse(old_pose[:, riders.anchors]) @ old_pose[:, riders.members]
        captured.carried[number] = carried
    new_pose[:, riders.members] = new_pose[:, riders.anchors] @ carried


def _follower_bases(group: BoneGroup, targeted: np.ndarray, old_pose: np.ndarray) -> np.ndarray:
    """The captured bases (F, n, 4, 4) of a batch's bones that only follow
    their parents (all of them where ``targeted`` is None): the same at every
    solve with these frames."""
    others = group if targeted is None else group.subset(~targeted)
    old_t = others.transforms(old_pose, old_pose.shape[0])
    return pose_to_basis(old_t, old_pose[:, list(others.members)])


def _take(transform: ParentTransform, mask: np.ndarray) -> ParentTransform:
    rotscale = transform.rotscale[:, mask]
    loc = rotscale if transform.loc is transform.rotscale else transform.loc[:, mask]
    post_scale = None if transform.post_scale is None else transform.post_scale[:, mask]
    return ParentTransform(rotscale, loc, post_scale)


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

    def __getitem__(self, index: int | slice | np.ndarray) -> Channels:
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
    def _joined(cls, join: Callable[..., np.ndarray], many: list[Channels], axis: int) -> Channels:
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

    def pick(name: str, new: np.ndarray, old: np.ndarray):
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
    location, rotation, scale = split_basis(basis)
    return Channels(
        location, rotation_channels(rotation, rotation_mode, reference), scale, rotation_mode
    )


def split_basis(basis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Location (F, n, 3), rotation matrices (F, n, 3, 3) and scale (F, n, 3) of
    bases (F, n, 4, 4), as Blender's ``mat4_to_loc_rot_size`` (a mirrored basis
    takes a negative scale; sheared rotations their nearest rotation)."""
    f, n = basis.shape[:2]
    location = basis[..., :3, 3].copy()
    # The 3x3 entries as rows (9, N): every step below is a few whole-row products.
    a = basis[..., :3, :3].reshape(-1, 9).T.copy()
    columns = a.reshape(3, 3, -1)  # [row, column]
    lengths = np.sqrt((columns * columns).sum(axis=0))  # (3, N), per column
    cofactors = columns[1, [1, 2, 0]] * columns[2, [2, 0, 1]]
    cofactors -= columns[1, [2, 0, 1]] * columns[2, [1, 2, 0]]
    negative = (columns[0] * cofactors).sum(axis=0) < 0
    scale = np.where(negative, -lengths, lengths)
    safe = np.where(scale != 0, scale, 1.0)
    unit = columns / safe  # each column divided by its (signed) length
    # Shear shows as columns that are not perpendicular (float32 captures are
    # orthogonal to about 1e-7 only; real shear is far more); a zero column
    # leaves no rotation either. Those take the nearest rotation.
    cosines = (unit[:, [0, 0, 1]] * unit[:, [1, 2, 2]]).sum(axis=0)
    bad = (np.abs(cosines).max(axis=0) > 1e-5) | (lengths == 0).any(axis=0)
    rotation = unit.reshape(9, -1).T.reshape(-1, 3, 3)
    if bad.any():
        u, _, vt = np.linalg.svd(rotation[bad])
        rotation[bad] = u @ vt
    return location, rotation.reshape(f, n, 3, 3), scale.T.reshape(f, n, 3)


def rotation_channels(
    rotation: np.ndarray, rotation_mode: str, reference: np.ndarray
) -> np.ndarray:
    """Rotation channels (F, n, width) of rotation matrices (F, n, 3, 3),
    continuous over the frames from ``reference`` (see ``decompose_many``)."""
    reference = np.asarray(reference, dtype=float)
    start = reference[0] if reference.ndim == 3 else reference
    if rotation_mode == "QUATERNION":
        return quaternion_sequence(rotation, start)
    if rotation_mode == "AXIS_ANGLE":
        return axis_angle_sequence(rotation, start)
    return euler_sequence(rotation, rotation_mode, reference)
