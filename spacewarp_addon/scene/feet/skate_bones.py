"""The bones that can show foot skate, chosen from the rest skeleton when the
lattice is built so that they are captured with the controls: IK chains whose
target hangs from a control, and FK end effectors at foot level below one. What
the warp then does to them is ``diagnostics.skate_risks``'s."""

from __future__ import annotations

from collections.abc import Sequence

import bpy

from ..blender.controls import ControlRef, bones_by_armature
from .legs import (
    at_foot_level,
    character_height,
    constrained,
    control_above,
    ik_chains,
    world_scale,
)

#: The key under which a Spacewarp lattice object keeps its risk bones (JSON).
RISKS_KEY = "_spacewarp_risks"


def risk_bones(armature_object: bpy.types.Object, control_bones: Sequence[str]) -> dict:
    """IK chains whose target is or hangs from a control ({control, target bone,
    root bone, chain length}: on Rigify the constraint's target is an MCH bone
    below ``foot_ik``) and FK end effectors below a control ({control, bone}):
    low leaf bones whose chain from the control has no constraint."""
    pose = armature_object.pose.bones
    bones = armature_object.data.bones
    controls = set(control_bones)
    scale = world_scale(armature_object)
    ik = [
        {
            "control": chain.control,
            "target": chain.target,
            "root": chain.bones[-1].name,
            "length": chain.length * scale,
        }
        for chain in ik_chains(armature_object, controls)
    ]
    height = character_height(armature_object)
    low = at_foot_level(armature_object, [b.head_local for b in bones])
    fk = []
    for bone, at_foot in zip(bones, low, strict=True):
        if bone.children or bone.name in controls or not at_foot:
            continue
        owner = control_above(bone, controls)
        if not owner:
            continue
        # Bones between the control and the effector that follow constraints (an
        # IK chain, Rigify's ORG/DEF bones) do not carry it rigidly.
        path = [bone.name, *(p.name for p in bone.parent_recursive)]
        between = path[: path.index(owner)]
        if any(constrained(pose[name]) for name in between):
            continue
        fk.append({"control": owner, "bone": bone.name, "height": height})
    return {"ik": ik, "fk": fk}


def extra_bones(risks_by_armature: dict) -> dict[str, list[str]]:
    return {
        name: sorted(
            {r["root"] for r in risks["ik"]}
            | {r["target"] for r in risks["ik"]}
            | {r["bone"] for r in risks["fk"]}
        )
        for name, risks in risks_by_armature.items()
    }


def risk_bones_by_armature(refs: Sequence[ControlRef]) -> dict:
    """{armature name: ``risk_bones``} of every armature among the controls ``refs``."""
    return {
        name: risk_bones(bpy.data.objects[name], bones)
        for name, bones in bones_by_armature(refs).items()
    }
