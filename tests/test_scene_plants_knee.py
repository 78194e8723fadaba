"""Knees of planted legs in real Blender: a stiff-legged walk (the FAIR zombie,
its stance knee near straight) stretched along its travel, where the root is
lowered for the feet to reach: no frame-to-frame knee jump the source has not."""

from pathlib import Path

import numpy as np
import pytest
from scenes import scale_lattice

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parent.parent
ZOMBIE = ROOT / "tests" / "data" / "fair_zombie_trim.bvh"
#: A knee may turn from one frame to the next at most this many degrees more
#: than the source's does (issue 22's goal).
KNEE_JUMP = 5.0


def _knee_angles(hip, knee, ankle):
    a, b = hip - knee, ankle - knee
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def _zombie(bpy, frames):
    bpy.ops.import_anim.bvh(
        filepath=str(ZOMBIE), update_scene_fps=True, axis_up="Z", axis_forward="Y"
    )
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = frames
    return rig


def _stretched_bake(bpy, rig, factor, plants=True):
    """Lattice on the hips stretched ``factor`` along the travel, baked on
    every frame: (lattice, legs, source and baked (F, 3 * legs, 4, 4) of each
    leg's thigh, shin and foot)."""
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture
    from spacewarp_addon.scene.feet.plants import plant_setup_of
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

    scene = bpy.context.scene
    assert bpy.ops.spacewarp.build_lattice(
        controls=f"{rig.name}:Hips", plants=plants, resolution=(3, 3, 3)
    ) == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    legs = plant_setup_of(lattice).legs
    refs = [ControlRef(leg.armature, b) for leg in legs for b in (leg.thigh, leg.shin, leg.foot)]
    frames = range(scene.frame_start, scene.frame_end + 1)
    source = capture(bpy.context, refs, frames).world_matrices()
    factors = np.ones(3)
    factors[np.argmax(kernel_lattice(lattice).box_size[:2])] = factor
    scale_lattice(lattice, factors)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    return lattice, legs, source, capture(bpy.context, refs, frames).world_matrices()


def _jumps(source, baked, i):
    """(F - 1,) how much more leg ``i``'s baked knee turns each frame than the
    source's (degrees)."""
    bend = _knee_angles(*(baked[:, 3 * i + k, :3, 3] for k in range(3)))
    own = _knee_angles(*(source[:, 3 * i + k, :3, 3] for k in range(3)))
    return np.abs(np.diff(bend)) - np.abs(np.diff(own))


def test_a_stiff_legged_walk_stretched_keeps_its_knees_continuous(empty_scene):
    import bpy

    from spacewarp_addon.scene.session import warp_of

    rig = _zombie(bpy, (2, 150))
    lattice, legs, source, baked = _stretched_bake(bpy, rig, 1.25)
    report = warp_of(bpy.context, lattice).plants
    assert report.max_lowering.get(f"{rig.name}:Hips", 0.0) > 0  # the root was lowered
    for i, leg in enumerate(legs):
        jumps = _jumps(source, baked, i)
        assert jumps.max() <= KNEE_JUMP, (leg.foot, jumps.max(), int(np.argmax(jumps)) + 2)
        # Bone lengths kept.
        for k in range(2):
            length = np.linalg.norm(
                np.diff(baked[:, 3 * i + k : 3 * i + k + 2, :3, 3], axis=1), axis=2
            )
            expected = np.linalg.norm(
                np.diff(source[:, 3 * i + k : 3 * i + k + 2, :3, 3], axis=1), axis=2
            )
            np.testing.assert_allclose(length, expected, rtol=1e-6)
