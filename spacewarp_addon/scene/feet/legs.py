"""Which bones are feet: found from an armature's rest skeleton, whatever the
bones are called (BVH, FBX/Mixamo, CMU, Rigify ORG/DEF chains), or named by
glob patterns.

An FK leg is a three-bone limb (thigh, shin, foot) whose channels decide its
pose: the two lowest leaf chains below the root with two long bones above the
foot. An IK foot is a control that an IK constraint of a low chain reaches
for (Rigify's ``foot_ik``: its constraint targets ``MCH-thigh_ik_target``,
which hangs from the control).
"""

from __future__ import annotations

import fnmatch
from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass

import bpy

import numpy as np

#: A limb bone is at least this share of the skeleton's size long.
LIMB_SHARE = 0.12
#: A bone at a foot's level (a foot, an ankle, a toe) is within this share of the
#: skeleton's height of its lowest point (see ``foot_level``).
FOOT_HEIGHT = 0.25
#: Bones shorter than this share of the skeleton's size are offsets, not joints.
TINY_SHARE = 0.01
#: Words in the names of bones that do not bend a limb.
HELPER_WORDS = ("twist", "roll", "share", "helper", "corrective", "jiggle")
#: Legs hang from the root within this share of the skeleton's size of each
#: other (along the bones); arms hang further, from the chest.
HIP_SLACK = 0.1
#: Name parts of a rig's duplicate chains (Rigify's, exporters').
DUPLICATE_MARKS = {"org", "mch", "def", "ik", "fk", "ctrl", "drv"}


@dataclass(frozen=True)
class Leg:
    """An FK leg of an armature: bone names, and the toe as a point (3,) in the
    foot bone's own space (its tail)."""

    armature: str
    thigh: str
    shin: str
    foot: str
    toe_offset: tuple[float, float, float]
    root: str = ""  # the nearest warped control above the thigh ("" for none)

    @property
    def label(self) -> str:
        return f"{self.armature}:{self.foot}"

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class IKFoot:
    """A world-space foot control that a leg's IK constraint reaches for."""

    armature: str
    control: str
    chain_root: str
    chain_length: float  # armature units

    @property
    def label(self) -> str:
        return f"{self.armature}:{self.control}"

    def as_dict(self) -> dict:
        return asdict(self)


def _rest_points(ob: bpy.types.Object) -> np.ndarray:
    """(2B, 3) the rest skeleton's heads then tails (armature space)."""
    bones = ob.data.bones
    return np.array([b.head_local for b in bones] + [b.tail_local for b in bones]).reshape(-1, 3)


def _world(ob: bpy.types.Object, points: np.ndarray) -> np.ndarray:
    matrix = np.array(ob.matrix_world)
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def _posed_points(ob: bpy.types.Object) -> np.ndarray:
    """(2B, 3) the posed skeleton's heads then tails (world space, as posed now)."""
    pose = ob.pose.bones
    return _world(ob, np.array([p.head for p in pose] + [p.tail for p in pose]).reshape(-1, 3))


def character_height(ob: bpy.types.Object) -> float:
    """Height of the skeleton (world units, the object's transform applied): the
    vertical extent of its rest or its current pose, whichever is taller (a BVH
    or an FBX whose rest lies down stands in its pose)."""
    if not len(ob.data.bones):
        return 0.0
    rest = _world(ob, _rest_points(ob))
    return float(max(np.ptp(rest[:, 2]), np.ptp(_posed_points(ob)[:, 2])))


def foot_level(points: np.ndarray) -> float:
    """The height (z) under which a point of a skeleton's ``points`` (N, 3) is at
    a foot's level: ``FOOT_HEIGHT`` of their height above the lowest."""
    z = points[:, 2]
    return float(z.min() + FOOT_HEIGHT * np.ptp(z))


def at_foot_level(ob: bpy.types.Object, points: np.ndarray) -> np.ndarray:
    """(N,) whether each of ``points`` (N, 3), armature ``ob``'s armature space,
    is at a foot's level in the rest skeleton: ``foot_level`` of its rest heads
    and tails, all with the object's transform applied (up is the world's)."""
    level = foot_level(_world(ob, _rest_points(ob)))
    return _world(ob, np.reshape(points, (-1, 3)))[:, 2] <= level


def world_scale(ob: bpy.types.Object) -> float:
    """How many world units one armature unit of ``ob`` is: its world matrix's
    largest axis scale (lengths along its bones, such as a chain's)."""
    return float(np.abs(np.array(ob.matrix_world.to_scale())).max())


def skeleton_size(ob: bpy.types.Object) -> float:
    """The rest skeleton's largest extent along an axis (armature units): its
    height or its arm span, whichever way it lies."""
    return float(np.ptp(_rest_points(ob), axis=0).max()) if len(ob.data.bones) else 0.0


def constrained(pose_bone: bpy.types.PoseBone) -> bool:
    """Whether constraints (enabled, with influence) move the pose bone."""
    return any(c.enabled and c.influence > 0 for c in pose_bone.constraints)


def control_above(
    bone: bpy.types.Bone | bpy.types.PoseBone, controls: Collection[str], include_self: bool = False
) -> str:
    """The nearest ancestor of ``bone`` (or the bone itself, ``include_self``)
    whose name is among ``controls``; "" for none."""
    chain = (bone, *bone.parent_recursive) if include_self else bone.parent_recursive
    return next((b.name for b in chain if b.name in controls), "")


def base_name(name: str) -> str:
    """A bone's name without its namespace (``mixamorig:``, ``char:rig:``,
    ``Armature|``), lower case."""
    return name.rsplit(":", 1)[-1].rsplit("|", 1)[-1].lower()


def is_helper(bone: bpy.types.Bone | bpy.types.PoseBone, size: float) -> bool:
    """Whether a bone does not bend a limb: near-zero length, or named as a
    twist, roll, share or helper bone."""
    name = base_name(bone.name)
    return bone.length < TINY_SHARE * size or any(word in name for word in HELPER_WORDS)


class _Skeleton:
    """An armature's bones as limb chains: each bone's main child is the one
    with the longest chain of limb bones below it (helpers count nothing), so
    a twist or share bone beside the thigh is never the leg's next joint."""

    def __init__(self, ob: bpy.types.Object):
        self.bones = ob.data.bones
        self.size = skeleton_size(ob)
        self.helper = {b.name: is_helper(b, self.size) for b in self.bones}
        self.below: dict[str, float] = {}
        for bone in reversed(_parents_first(self.bones)):
            own = 0.0 if self.helper[bone.name] else bone.length
            below = (self.below[c.name] for c in bone.children)
            self.below[bone.name] = own + max(below, default=0.0)

    def main_child(self, bone: bpy.types.Bone | bpy.types.PoseBone):
        children = sorted(bone.children, key=lambda c: (self.helper[c.name], -self.below[c.name]))
        return children[0] if children and self.below[children[0].name] > 0 else None

    def branches(self, bone: bpy.types.Bone | bpy.types.PoseBone) -> bool:
        """Whether more than one limb hangs from ``bone`` (a spine's legs and
        neck; a twist bone beside the main child is no limb)."""
        main = self.main_child(bone)
        if main is None:
            return False
        limbs = [c for c in bone.children if self.below[c.name] >= 0.5 * self.below[main.name]]
        return len(limbs) > 1

    def chains(self):
        """Lists of the limb bones (helpers left out) from each bone that is
        not its parent's main child, down its main children."""
        for start in self.bones:
            if start.parent is not None and self.main_child(start.parent) == start:
                continue
            chain, bone = [], start
            while bone is not None:
                if not self.helper[bone.name]:
                    chain.append(bone)
                bone = self.main_child(bone)
            yield chain

    def limbs(self):
        """(thigh, shin, foot) of every chain with two long segments in a row
        (joint to next joint), the thigh not a branching bone (a spine): the
        pair of the longest total length, the foot the joint below them."""
        long = LIMB_SHARE * self.size
        for chain in self.chains():
            heads = np.array([b.head_local for b in chain]).reshape(-1, 3)
            segment = np.linalg.norm(np.diff(heads, axis=0), axis=1)
            pairs = [
                i
                for i in range(len(chain) - 2)
                if segment[i] >= long and segment[i + 1] >= long and not self.branches(chain[i])
            ]
            if pairs:
                i = max(pairs, key=lambda k: segment[k] + segment[k + 1])
                yield chain[i], chain[i + 1], chain[i + 2]


def _parents_first(bones: Sequence) -> list:
    out, stack = [], [b for b in bones if b.parent is None]
    while stack:
        bone = stack.pop()
        out.append(bone)
        stack.extend(bone.children)
    return out


def _leg(
    ob: bpy.types.Object,
    thigh: bpy.types.Bone | bpy.types.PoseBone,
    shin: bpy.types.Bone | bpy.types.PoseBone,
    foot: bpy.types.Bone | bpy.types.PoseBone,
) -> Leg:
    return Leg(ob.name, thigh.name, shin.name, foot.name, (0.0, float(foot.length), 0.0))


def _leg_of_foot(ob: bpy.types.Object, foot: bpy.types.Bone | bpy.types.PoseBone) -> Leg | None:
    """The leg above a foot bone named by the animator: its nearest limb bones
    above (twist and helper bones skipped)."""
    size = skeleton_size(ob)
    above = [b for b in foot.parent_recursive if not is_helper(b, size)][:2]
    return _leg(ob, above[1], above[0], foot) if len(above) == 2 else None


def _free(ob: bpy.types.Object, leg: Leg) -> bool:
    """Whether the leg's own channels decide its pose (no constraint moves it)."""
    pose = ob.pose.bones
    return not any(constrained(pose[b]) for b in (leg.thigh, leg.shin, leg.foot))


def find_legs(ob: bpy.types.Object, patterns: str = "") -> list[Leg]:
    """The FK legs of armature object ``ob``: the feet named by ``patterns``
    (``;``-separated globs of foot bone names), or found from the skeleton."""
    bones = ob.data.bones
    if not len(bones):
        return []
    if patterns.strip():
        globs = [p.strip() for p in patterns.split(";") if p.strip()]
        feet = [b for b in bones if any(fnmatch.fnmatchcase(b.name, g) for g in globs)]
        legs = [leg for leg in (_leg_of_foot(ob, b) for b in feet) if leg is not None]
        return [leg for leg in legs if _free(ob, leg)]
    limbs = list(_Skeleton(ob).limbs())
    if not limbs:
        return []
    legs = _standing_limbs(ob, limbs)
    # Duplicate chains (DEF/ORG/MCH, IK/FK): the one that deforms.
    deforming = [leg for leg in legs if all(bones[b].use_deform for b in _names(leg))]
    legs = [leg for leg in (deforming or legs) if _free(ob, leg)]
    return _distinct(ob, legs)


def why_no_legs(ob: bpy.types.Object) -> str:
    """Why ``find_legs`` finds no leg on armature ``ob``, in a phrase."""
    limbs = list(_Skeleton(ob).limbs()) if len(ob.data.bones) else []
    if not limbs:
        return "no leg (two long bones above a foot) in its skeleton"
    posed = _posed_points(ob)
    row = {b.name: i for i, b in enumerate(ob.pose.bones)}
    down = np.array([posed[row[t.name]] - posed[row[f.name]] for t, _, f in limbs])
    if not (down[:, 2] > 0.5 * np.linalg.norm(down, axis=1)).any():
        return "its legs do not stand as posed (imported lying down? try another up axis)"
    return "no free leg (channels that no constraint overrides) with a foot on the ground"


def _names(leg: Leg) -> tuple[str, str, str]:
    return leg.thigh, leg.shin, leg.foot


def _standing_limbs(ob: bpy.types.Object, limbs: Sequence[tuple]) -> list[Leg]:
    """The limbs that are legs: their foot low and below their hip, in the rest
    skeleton if any limb stands there, else as posed now (where a hand may be
    low too, so only the limbs that hang nearest the root, hips before
    shoulders, and in pairs); and standing as posed now (a clip imported lying
    down has no ground to plant on)."""
    rest, posed = _world(ob, _rest_points(ob)), _posed_points(ob)
    # Rows of heads: the armature's bones' order, the pose's order.
    order = {id(rest): ob.data.bones, id(posed): ob.pose.bones}
    rows = {key: {b.name: i for i, b in enumerate(seq)} for key, seq in order.items()}

    def stands(
        points: np.ndarray,
        thigh: bpy.types.Bone | bpy.types.PoseBone,
        foot: bpy.types.Bone | bpy.types.PoseBone,
    ):
        row = rows[id(points)]
        down = points[row[thigh.name]] - points[row[foot.name]]
        return down[2] > 0.5 * np.linalg.norm(down)

    def low(points: np.ndarray, foot: bpy.types.Bone | bpy.types.PoseBone):
        return points[rows[id(points)][foot.name], 2] <= foot_level(points)

    upright = any(stands(rest, thigh, foot) for thigh, _, foot in limbs)
    points = rest if upright else posed
    from_root = {t.name: sum(b.length for b in t.parent_recursive) for t, _, _ in limbs}
    nearest = min(from_root.values()) + HIP_SLACK * skeleton_size(ob)
    chosen = [
        limb
        for limb in limbs
        if (upright or from_root[limb[0].name] <= nearest)  # else an arm
        and stands(points, limb[0], limb[2])
        and low(points, limb[2])
        and stands(posed, limb[0], limb[2])
    ]
    if not upright:  # a pose may be anything: only legs that come in pairs
        chosen = [a for a in chosen if any(_twins(a, b) for b in limbs if b is not a)]
    # Legs come in pairs: a leg's twin (same attachment, same lengths) is a leg
    # too, lifted as it may be now (a kick, a dance step).
    chosen += [
        limb for limb in limbs if limb not in chosen and any(_twins(limb, c) for c in chosen)
    ]
    return [_leg(ob, *limb) for limb in limbs if limb in chosen]


def _attachment(bone: bpy.types.Bone | bpy.types.PoseBone):
    """The nearest ancestor of ``bone`` that branches (more than one child)."""
    return next((b for b in bone.parent_recursive if len(b.children) > 1), None)


def _twins(a: tuple, b: tuple) -> bool:
    """Whether limbs ``a`` and ``b`` (thigh, shin, foot) mirror each other."""
    pairs = zip(a, b, strict=True)
    same = all(abs(x.length - y.length) <= 0.05 * max(x.length, y.length) for x, y in pairs)
    return same and _attachment(a[0]) == _attachment(b[0])


def _distinct(ob: bpy.types.Object, legs: list[Leg]) -> list[Leg]:
    """Legs without duplicates: of chains whose hip and foot coincide, the one
    whose names carry no ORG/MCH/DEF/IK/FK mark."""
    size, bones = skeleton_size(ob), ob.data.bones

    def marked(leg: Leg):
        return sum(_is_marked(b) for b in _names(leg))

    out: list[Leg] = []
    for leg in sorted(legs, key=marked):
        hip, foot = np.array(bones[leg.thigh].head_local), np.array(bones[leg.foot].head_local)
        if not any(
            np.linalg.norm(hip - np.array(bones[o.thigh].head_local)) < 0.02 * size
            and np.linalg.norm(foot - np.array(bones[o.foot].head_local)) < 0.02 * size
            for o in out
        ):
            out.append(leg)
    return sorted(out, key=lambda leg: list(bones.keys()).index(leg.foot))


def _is_marked(name: str) -> bool:
    parts = base_name(name).replace("-", "_").replace(".", "_").split("_")
    return any(part in DUPLICATE_MARKS for part in parts)


@dataclass(frozen=True)
class IKChain:
    """An IK constraint of armature ``ob`` whose target is or hangs from a
    control (on Rigify the target is an MCH bone below ``foot_ik``): the bone
    that owns it, its target bone, that control, the chain's bones from the
    owner up, and its length (armature units)."""

    owner: object
    target: str
    control: str
    bones: tuple
    length: float


def ik_chains(ob: bpy.types.Object, controls: Collection[str]) -> list[IKChain]:
    """The IK chains of armature ``ob`` that the bone names ``controls`` drive."""
    controls, bones, out = set(controls), ob.data.bones, []
    for pb in ob.pose.bones:
        for con in pb.constraints:
            if con.type != "IK" or con.target != ob or con.subtarget not in bones:
                continue
            control = control_above(bones[con.subtarget], controls, include_self=True)
            if not control:
                continue
            chain = (pb.bone, *pb.bone.parent_recursive)
            if con.chain_count > 0:
                chain = chain[: con.chain_count]
            length = float(sum(b.length for b in chain))
            out.append(IKChain(pb.bone, con.subtarget, control, chain, length))
    return out


def find_ik_feet(ob: bpy.types.Object, controls: Collection[str]) -> list[IKFoot]:
    """IK-driven feet among the bone names ``controls`` of armature ``ob``: the
    control an IK constraint's target hangs from (or is), for chains that end
    near the ground."""
    if not len(ob.data.bones):
        return []
    chains = ik_chains(ob, controls)
    low = at_foot_level(ob, [chain.owner.tail_local for chain in chains])
    out = {}
    for chain, at_foot in zip(chains, low, strict=True):
        if not at_foot:
            continue  # an arm, a tail, a spine
        foot = IKFoot(ob.name, chain.control, chain.bones[-1].name, chain.length)
        out.setdefault(chain.control, foot)
    return list(out.values())
