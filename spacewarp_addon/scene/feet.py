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
from dataclasses import asdict, dataclass

import numpy as np

#: A limb bone is at least this share of the character's height long.
LIMB_SHARE = 0.12
#: A foot's head is within this share of the height of the skeleton's lowest point.
FOOT_HEIGHT = 0.25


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


def character_height(ob) -> float:
    """Height of the rest skeleton (world units, the object's scale applied)."""
    bones = ob.data.bones
    if not len(bones):
        return 0.0
    points = np.array([b.head_local for b in bones] + [b.tail_local for b in bones])
    scale = float(np.abs(np.array(ob.matrix_world.to_scale())).max())
    return float(np.ptp(points[:, 2])) * scale


def _rest_height(ob) -> tuple[float, float]:
    bones = ob.data.bones
    points = np.array([b.head_local for b in bones] + [b.tail_local for b in bones])
    return float(points[:, 2].min()), float(np.ptp(points[:, 2]))


def constrained(pose_bone) -> bool:
    """Whether constraints (enabled, with influence) move the pose bone."""
    return any(c.enabled and c.influence > 0 for c in pose_bone.constraints)


def _leg_of_foot(ob, foot) -> Leg | None:
    """The leg above a foot bone: its parent and grandparent, when they have
    no constraints (their channels decide their pose)."""
    shin = foot.parent
    thigh = shin.parent if shin is not None else None
    if thigh is None:
        return None
    pose = ob.pose.bones
    if any(constrained(pose[b.name]) for b in (thigh, shin, foot)):
        return None
    return Leg(ob.name, thigh.name, shin.name, foot.name, (0.0, float(foot.length), 0.0))


def find_legs(ob, patterns: str = "") -> list[Leg]:
    """The FK legs of armature object ``ob``: the feet named by ``patterns``
    (``;``-separated globs of foot bone names), or found from the skeleton."""
    bones = ob.data.bones
    if not len(bones):
        return []
    if patterns.strip():
        globs = [p.strip() for p in patterns.split(";") if p.strip()]
        feet = [b for b in bones if any(fnmatch.fnmatchcase(b.name, g) for g in globs)]
        return [leg for leg in (_leg_of_foot(ob, b) for b in feet) if leg is not None]
    lowest, height = _rest_height(ob)
    if height <= 0:
        return []

    def long(bone):
        return bone is not None and bone.length >= LIMB_SHARE * height

    found = {}
    for leaf in bones:
        if leaf.children:
            continue
        path = [leaf, *leaf.parent_recursive]
        for i in range(1, len(path)):
            shin = path[i]
            if long(shin) and long(shin.parent):
                foot = path[i - 1]
                if foot.head_local[2] <= lowest + FOOT_HEIGHT * height:
                    found[foot.name] = foot
                break
    # The two lowest, by the height of their lowest point, on legs that stand.
    feet = sorted(found.values(), key=lambda b: min(b.head_local[2], b.tail_local[2]))[:2]
    legs = [leg for leg in (_leg_of_foot(ob, b) for b in feet) if leg is not None]
    return [leg for leg in legs if _stands(ob, leg)]


def _stands(ob, leg: Leg) -> bool:
    """Whether the leg points down in world space as posed now: a clip imported
    lying down (a Z-up BVH read as Y-up) has no ground to plant on."""
    pose = ob.pose.bones
    matrix = np.array(ob.matrix_world)
    hip = matrix[:3, :3] @ np.array(pose[leg.thigh].head) + matrix[:3, 3]
    ankle = matrix[:3, :3] @ np.array(pose[leg.foot].head) + matrix[:3, 3]
    down = hip - ankle
    return bool(down[2] > 0.5 * np.linalg.norm(down))


def find_ik_feet(ob, controls) -> list[IKFoot]:
    """IK-driven feet among the bone names ``controls`` of armature ``ob``: the
    control an IK constraint's target hangs from (or is), for chains that end
    near the ground."""
    controls = set(controls)
    lowest, height = _rest_height(ob)
    bones = ob.data.bones
    out = {}
    for pb in ob.pose.bones:
        for con in pb.constraints:
            if con.type != "IK" or con.target != ob or not con.subtarget:
                continue
            if pb.bone.tail_local[2] > lowest + FOOT_HEIGHT * height:
                continue  # an arm, a tail, a spine
            target = bones.get(con.subtarget)
            if target is None:
                continue
            chain_up = (target, *target.parent_recursive)
            owner = next((b.name for b in chain_up if b.name in controls), None)
            if owner is None:
                continue
            chain = [pb.bone, *pb.bone.parent_recursive]
            if con.chain_count > 0:
                chain = chain[: con.chain_count]
            length = float(sum(b.length for b in chain))
            out.setdefault(owner, IKFoot(ob.name, owner, chain[-1].name, length))
    return list(out.values())
