"""Where a warp will make feet skate, from a Spacewarp lattice's captured motion:
IK chains the warp stretches beyond their reach, and FK end effectors that
slide during their plants because a warped root carries them."""

from __future__ import annotations

import json

import bpy

import numpy as np

from ...kernel import Lattice, deform, warp_matrices
from ...kernel.footskate import plants, reach_ratio, reach_severity, slide_severity, slide_speed
from ...kernel.overlay import DEFAULT_COLORS, OverlayGeometry
from ...kernel.rotation import affine_inverse
from ..capture.samples import ArmatureSamples, has_samples, stored_samples
from ..feet.plants import plant_setup_of
from ..feet.skate_bones import RISKS_KEY
from ..lattice.lattice_object import kernel_lattice, warp_options

#: A planted foot moves less than this share of the character's height per frame
#: (and a warped one sliding more than that warns), and is within this share of
#: its lowest point.
PLANT_STEP = 0.005
PLANT_HEIGHT = 0.07


def footskate(context: bpy.types.Context, lattice_object: bpy.types.Object) -> dict:
    """Per risk: kind ("overreach" or "slide"), the control, the bone, the
    severity per frame (F,), and the warped positions (F, 3) to mark."""
    if RISKS_KEY not in lattice_object or not has_samples(lattice_object):
        return {"risks": [], "frames": np.zeros(0)}
    described = json.loads(lattice_object[RISKS_KEY])
    samples = stored_samples(lattice_object)
    lattice = kernel_lattice(
        lattice_object,
        context.evaluated_depsgraph_get(),
        **warp_options(lattice_object.spacewarp),
    )
    world = samples.world_matrices()
    column = {ref.label: c for c, ref in enumerate(samples.controls)}
    planted = _planted_bones(lattice_object)
    risks = []
    for name, found in described.items():
        arm = samples.armatures.get(name)
        if arm is None:
            continue
        for chain in found["ik"]:
            risk = _overreach(lattice, arm, name, chain, world, column)
            if risk is not None:
                risks.append(risk)
        for effector in found["fk"]:
            # A planted foot moves less than 0.5% of the character's height a frame.
            step = PLANT_STEP * effector["height"]
            if effector["bone"] not in arm.extra or effector["bone"] in planted:
                continue
            source_world = arm.world @ arm.extra[effector["bone"]]
            position = source_world[:, :3, 3]
            control = world[:, column[f"{name}:{effector['control']}"]]
            warped_control = warp_matrices(lattice, control).matrices
            relative = np.linalg.inv(control) @ source_world
            warped = (warped_control @ relative)[:, :3, 3]
            height = position[:, 2].min() + PLANT_HEIGHT * effector["height"]
            # Frames where the source effector stands (``planted`` stays the
            # names of the bones kept planted, for the next effectors).
            standing = plants(position, speed=step, height=height)
            speed = slide_speed(warped, standing)
            risks.append(
                {
                    "kind": "slide",
                    "control": f"{name}:{effector['control']}",
                    "bone": effector["bone"],
                    "severity": slide_severity(speed, step),
                    "positions": warped,
                }
            )
    return {"risks": risks, "frames": samples.frames}


def _overreach(
    lattice: Lattice,
    arm: ArmatureSamples,
    name: str,
    chain: dict,
    world: np.ndarray,
    column: dict[str, int],
) -> dict | None:
    """The overreach risk of one IK chain ({kind, control, bone, severity (F,),
    positions (F, 3)}), from the controls' source world matrices (F, C, 4, 4)
    and their columns by label; None where its bones were not captured."""
    target_bone = chain.get("target", chain["control"])
    if chain["root"] not in arm.extra or target_bone not in arm.extra:
        return None
    control = world[:, column[f"{name}:{chain['control']}"]]
    root = (arm.world @ arm.extra[chain["root"]])[:, :3, 3]
    # The constraint's target hangs from the control: carried by its warp.
    target = arm.world @ arm.extra[target_bone]
    warped_control = warp_matrices(lattice, control).matrices
    warped_target = (warped_control @ affine_inverse(control) @ target)[:, :3, 3]
    ratio = reach_ratio(deform(lattice, root), warped_target, chain["length"])
    source_ratio = reach_ratio(root, target[:, :3, 3], chain["length"])
    return {
        "kind": "overreach",
        "control": f"{name}:{chain['control']}",
        "bone": chain["root"],
        "severity": reach_severity(ratio, source_ratio),
        "positions": warped_target,
    }


def _planted_bones(lattice_object: bpy.types.Object) -> set[str]:
    """Bones kept still during their contacts: the feet of the planted legs and
    every bone below them (by name)."""
    if not lattice_object.spacewarp.plants:
        return set()
    out = set()
    for leg in plant_setup_of(lattice_object).legs:
        ob = bpy.data.objects.get(leg.armature)
        bone = ob.data.bones.get(leg.foot) if ob is not None else None
        if bone is not None:
            out |= {bone.name, *(b.name for b in bone.children_recursive)}
    return out


def risk_geometry(result: dict, colors: np.ndarray = DEFAULT_COLORS) -> OverlayGeometry:
    """A dot per frame where a risk warns, coloured by its severity."""
    points, point_colors = [], []
    for risk in result["risks"]:
        warn = risk["severity"] > 0
        points.append(risk["positions"][warn])
        point_colors.append(colors[risk["severity"][warn]])
    positions = np.concatenate(points) if points else np.zeros((0, 3))
    colours = np.concatenate(point_colors) if point_colors else np.zeros((0, 4))
    empty = np.zeros((0, 3))
    return OverlayGeometry(empty, np.zeros((0, 4)), np.zeros((0, 2), int), positions, colours)


def footskate_warnings(result: dict) -> list[dict]:
    """[{kind, control, bone, frames}] of every risk that warns somewhere."""
    out = []
    frames = np.asarray(result["frames"]).astype(int)
    for risk in result["risks"]:
        warn = risk["severity"] > 0
        if warn.any():
            out.append(
                {
                    "kind": risk["kind"],
                    "control": risk["control"],
                    "bone": risk["bone"],
                    "frames": frames[warn].tolist(),
                }
            )
    return out
