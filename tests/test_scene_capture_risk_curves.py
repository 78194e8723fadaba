"""The foot-skate risk bones (IK targets, IK chain roots, FK end effectors)
captured without stepping frames on Rigify's basic human: posed from the
controls' F-curves through the constraints on their way (Copy Location of the
foot roll or hand, the heel roll and rock bones, Damped Track swings, spine
bones mixed half with the hips and chest), equal to what ``frame_set`` gives
to the float32 precision Blender evaluates in, and the warnings they make the
same. A constraint the model does not follow exactly steps frames as before."""

import json

import numpy as np
import pytest
from scenes import RIGIFY_CONTROLS, bend_lattice

pytestmark = pytest.mark.blender

FRAMES = range(1, 25)
#: Positions to this many float32 ulps of their size (Blender's own products
#: through a chain of bones round off to about one).
POSITION_ULPS = 4.0


def _ulps(a, b) -> float:
    """The largest difference of (..., 3) positions in float32 ulps of their size."""
    scale = np.maximum(np.abs(a), np.abs(b)).max()
    return float(np.abs(a - b).max() / np.spacing(np.float32(scale)))


def _capture_both_ways(bpy, bones=RIGIFY_CONTROLS):
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture, capture_with_paths
    from spacewarp_addon.scene.feet.skate_bones import extra_bones, risk_bones_by_armature

    refs = [ControlRef("rig", name) for name in bones]
    extras = extra_bones(risk_bones_by_armature(refs))
    fast, paths = capture_with_paths(bpy.context, refs, FRAMES, extra_bones=extras)
    stepped = capture(bpy.context, refs, FRAMES, extra_bones=extras, step_all=True)
    return fast.armatures["rig"], stepped.armatures["rig"], paths, extras["rig"]


@pytest.mark.parametrize("scene", ["walk", "steps", "cycle"])
def test_risk_bones_from_fcurves_equal_frame_stepping(scene, request):
    import bpy

    request.getfixturevalue(f"rigify_{scene}")
    fast, stepped, paths, extras = _capture_both_ways(bpy)
    assert "extra bones" not in paths, paths  # none stepped
    assert set(paths.values()) == {"F-curves"}
    assert set(extras) >= {"thigh_ik.L", "MCH-thigh_ik_target.R", "upper_arm_ik.L"}
    assert fast.extra.keys() == stepped.extra.keys() == set(extras)
    for bone in extras:
        a, b = fast.extra[bone], stepped.extra[bone]
        assert _ulps(a[:, :3, 3], b[:, :3, 3]) <= POSITION_ULPS, bone
        if not bone.startswith(("thigh_ik.", "upper_arm_ik.")):  # IK roots: heads only
            np.testing.assert_allclose(a, b, atol=1e-6, err_msg=bone)
    # The motion is real: the targets and the roots move.
    for bone in ("MCH-thigh_ik_target.L", "thigh_ik.L", "upper_arm_ik.R"):
        assert np.ptp(fast.extra[bone][:, :3, 3], axis=0).max() > 1e-3, bone


def test_the_risk_bones_step_no_frame_on_the_rigify_walk(rigify_walk, counted):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture_with_paths
    from spacewarp_addon.scene.feet.skate_bones import extra_bones, risk_bones_by_armature

    refs = [ControlRef("rig", name) for name in RIGIFY_CONTROLS]
    extras = extra_bones(risk_bones_by_armature(refs))
    samples, paths = capture_with_paths(bpy.context, refs, FRAMES, extra_bones=extras)
    assert set(paths.values()) == {"F-curves"}
    assert set(samples.armatures["rig"].extra) == set(extras["rig"])
    # One evaluated frame reads the held parent-switch bones; nothing steps.
    assert len(counted) <= 1, counted
    counted.clear()
    capture_with_paths(bpy.context, refs, FRAMES, extra_bones=extras, step_all=True)
    assert counted == list(FRAMES)


def test_an_active_limit_distance_steps_frames_for_its_leg(rigify_walk, counted):
    """IK Stretch 0 switches on the leg's Limit Distance (not modeled): that
    leg's target and root step frames, the same as stepping everything."""
    import bpy

    rigify_walk.pose.bones["thigh_parent.L"]["IK_Stretch"] = 0.0
    rigify_walk.update_tag()
    fast, stepped, paths, extras = _capture_both_ways(bpy)
    why = paths["extra bones"]
    assert why.startswith("frames (") and "thigh_ik" in why, why
    assert len(counted) >= len(FRAMES)
    for bone in extras:
        assert _ulps(fast.extra[bone][:, :3, 3], stepped.extra[bone][:, :3, 3]) <= POSITION_ULPS


def test_the_warnings_are_the_same_as_from_stepped_frames(rigify_steps):
    import bpy

    from spacewarp_addon.scene.capture.samples import SAMPLES_KEY, SampleSet, capture
    from spacewarp_addon.scene.diagnostics.skate_risks import footskate, footskate_warnings
    from spacewarp_addon.scene.feet.skate_bones import RISKS_KEY, extra_bones

    controls = ";".join(f"rig:{n}" for n in RIGIFY_CONTROLS)
    assert bpy.ops.spacewarp.build_lattice(controls=controls) == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    bend_lattice(lattice, np.random.default_rng(3), amount=0.5)
    fast = footskate(bpy.context, lattice)
    samples = SampleSet.from_idprop(lattice[SAMPLES_KEY])
    extras = extra_bones(json.loads(lattice[RISKS_KEY]))
    lattice[SAMPLES_KEY] = capture(
        bpy.context, samples.controls, samples.frames, extra_bones=extras, step_all=True
    ).to_idprop()
    stepped = footskate(bpy.context, lattice)
    assert footskate_warnings(fast) == footskate_warnings(stepped)
    assert any(r["kind"] == "overreach" for r in fast["risks"])
    for a, b in zip(fast["risks"], stepped["risks"], strict=True):
        assert (a["kind"], a["bone"]) == (b["kind"], b["bone"])
        np.testing.assert_array_equal(a["severity"], b["severity"])
        np.testing.assert_allclose(a["positions"], b["positions"], atol=1e-5)


def test_the_mixed_set_with_keyed_hips_poses_its_risk_bones_too(rigify_walk):
    """The hips (keyed, no control) between the torso and the spine bones that
    mix half of them come from their F-curves on the way to the thighs' roots;
    the head and the FK arm, below constraints, still step."""
    import bpy

    hips, chest = rigify_walk.pose.bones["hips"], rigify_walk.pose.bones["chest"]
    for frame, angle in ((1, 0.0), (12, 0.3), (24, -0.2)):
        hips.rotation_quaternion = (np.cos(angle / 2), 0, np.sin(angle / 2), 0)
        hips.location = (0.05 * angle, 0, 0.02 * angle)
        chest.rotation_quaternion = (np.cos(angle / 3), np.sin(angle / 3), 0, 0)
        for bone in (hips, chest):
            bone.keyframe_insert("rotation_quaternion", frame=frame)
        hips.keyframe_insert("location", frame=frame)
    mixed = (*RIGIFY_CONTROLS, "chest", "head", "upper_arm_fk.L")
    fast, stepped, paths, extras = _capture_both_ways(bpy, mixed)
    assert "extra bones" not in paths, paths
    assert paths["rig:head"].startswith("frames (")
    for bone in extras:
        assert _ulps(fast.extra[bone][:, :3, 3], stepped.extra[bone][:, :3, 3]) <= POSITION_ULPS
