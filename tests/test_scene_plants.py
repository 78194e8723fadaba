"""Feet kept planted through a warp, in real Blender: FK legs of mocap skeletons
(two-bone IK, the root lowered where a foot is out of reach) and IK foot
controls of a Rigify walk under an animated lattice."""

from pathlib import Path

import numpy as np
import pytest
from conftest import KICK, WALK, PanelRecorder
from scenes import scale_lattice, world_at

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parent.parent


def _import(bpy, path, frames):
    bpy.ops.import_anim.bvh(filepath=str(path), update_scene_fps=True)
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = frames
    return rig


def _build(bpy, controls, **options):
    assert bpy.ops.spacewarp.build_lattice(controls=";".join(controls), **options) == {"FINISHED"}
    return [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]


def _world(bpy, refs, frames):
    from spacewarp_addon.scene.capture.samples import capture

    return capture(bpy.context, refs, frames).world_matrices()


def _contact_mask(lattice, foot, frames):
    from spacewarp_addon.scene.feet.plants import stored_contacts

    mask = np.zeros(len(frames), dtype=bool)
    for c in stored_contacts(lattice.spacewarp):
        if c.foot == foot:
            mask[int(c.start - frames[0]) : int(c.end - frames[0]) + 1] = True
    return mask


def _slide(positions, mask):
    """Mean speed (units per frame) over the frames of ``mask``."""
    speed = np.linalg.norm(np.gradient(positions, axis=0), axis=1)
    return float(speed[mask].mean())


def _leg_refs(lattice):
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.feet.plants import plant_setup_of

    legs = plant_setup_of(lattice).legs
    refs = [ControlRef(leg.armature, b) for leg in legs for b in (leg.thigh, leg.shin, leg.foot)]
    return legs, refs


def test_feet_are_found_from_the_skeleton_and_their_contacts_from_the_motion(empty_scene):
    import bpy

    from spacewarp_addon.scene.feet.plants import plant_setup_of, stored_contacts

    rig = _import(bpy, WALK, (2, 301))
    lattice = _build(bpy, [f"{rig.name}:Hips"])
    setup = plant_setup_of(lattice)
    assert sorted((leg.thigh, leg.shin, leg.foot) for leg in setup.legs) == [
        ("LeftUpLeg", "LeftLeg", "LeftFoot"),
        ("RightUpLeg", "RightLeg", "RightFoot"),
    ]
    assert {leg.root for leg in setup.legs} == {"Hips"}
    # The legs are captured, not added to what the user chose.
    assert [c.bone for c in lattice.spacewarp.controls] == ["Hips"]
    contacts = stored_contacts(lattice.spacewarp)
    for leg in setup.legs:
        mine = [c for c in contacts if c.foot == leg.label]
        # A 120 fps walk: a stance (heel strike to toe off) of about 0.85 s per
        # stride of about 1.4 s.
        assert 2 <= len(mine) <= 4
        assert all(80 <= c.end - c.start + 1 <= 120 for c in mine if c.start > 2 and c.end < 301)
    # Contacts are editable data, saved with the file, listed in the panel.
    item = lattice.spacewarp.contacts[0]
    item.end = item.start + 5
    assert stored_contacts(lattice.spacewarp)[0].end == item.start + 5
    bpy.context.view_layer.objects.active = lattice
    panel = PanelRecorder()
    bpy.types.VIEW3D_PT_spacewarp.draw(panel, bpy.context)
    assert ("prop", "plants") in panel.calls
    assert ("list", "SPACEWARP_UL_contacts", "contacts", len(contacts)) in panel.calls
    count = len(contacts)
    assert bpy.ops.spacewarp.remove_contact() == {"FINISHED"}
    foot = setup.legs[0].label
    assert bpy.ops.spacewarp.add_contact(foot=foot, start=40, end=30) == {"FINISHED"}
    assert stored_contacts(lattice.spacewarp)[-1] == type(contacts[0])(foot, 30, 40)
    assert len(lattice.spacewarp.contacts) == count
    assert bpy.ops.spacewarp.detect_contacts() == {"FINISHED"}
    assert stored_contacts(lattice.spacewarp) == contacts
    # Named feet override the search.
    other = _build(bpy, [f"{rig.name}:Hips"], feet=f"{rig.name}:Left*Foot")
    assert [leg.foot for leg in plant_setup_of(other).legs] == ["LeftFoot"]


@pytest.mark.parametrize(
    ("clip", "frames"), [(WALK, (2, 301)), (KICK, (1, 201))], ids=["walk", "kick"]
)
def test_fk_feet_stay_planted_under_a_stretch(empty_scene, clip, frames):
    import bpy

    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice
    from spacewarp_addon.scene.session import warp_of

    rig = _import(bpy, clip, frames)
    scene = bpy.context.scene
    frame_range = range(scene.frame_start, scene.frame_end + 1)
    results = {}
    for plants in (False, True):
        lattice = _build(bpy, [f"{rig.name}:Hips"], plants=plants, resolution=(3, 3, 3))
        legs, refs = _leg_refs(lattice)
        source = _world(bpy, refs, frame_range)
        factors = np.ones(3)
        factors[np.argmax(kernel_lattice(lattice).box_size[:2])] = 1.15  # along the travel
        scale_lattice(lattice, factors)
        assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
        baked = _world(bpy, refs, frame_range)
        results[plants] = (lattice, legs, source, baked)
        if not plants:
            assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
            np.testing.assert_allclose(_world(bpy, refs, frame_range), source, atol=1e-5)
            bpy.data.objects.remove(lattice)
    lattice, legs, source, baked = results[True]
    for i, leg in enumerate(legs):
        mask = _contact_mask(lattice, leg.label, frame_range)
        assert mask.sum() > 20
        foot = 3 * i + 2
        source_slide = _slide(source[:, foot, :3, 3], mask)
        planted = _slide(baked[:, foot, :3, 3], mask)
        _, _, _, plain = results[False]
        unplanted = _slide(plain[:, foot, :3, 3], mask)
        assert planted <= 1.1 * source_slide, (leg.foot, planted / source_slide)
        assert unplanted > 1.1 * source_slide  # what it fixes: beyond the goal without
        # Bone lengths kept, the knee continuous.
        hip, knee, ankle = (baked[:, 3 * i + k, :3, 3] for k in range(3))
        for a, b, k in ((hip, knee, 0), (knee, ankle, 1)):
            length = np.linalg.norm(
                source[:, 3 * i + k + 1, :3, 3] - source[:, 3 * i + k, :3, 3], axis=1
            )
            np.testing.assert_allclose(np.linalg.norm(b - a, axis=1), length, rtol=1e-6, atol=1e-6)
        bend = _knee_angles(hip, knee, ankle)
        source_bend = _knee_angles(*(source[:, 3 * i + k, :3, 3] for k in range(3)))
        assert np.abs(np.diff(bend)).max() <= max(5.0, 1.5 * np.abs(np.diff(source_bend)).max())
    # The root: lowered only where a foot is out of reach, by little, and reported.
    report = warp_of(bpy.context, lattice).plants
    hips = f"{rig.name}:Hips"
    character = _height(rig)
    assert report.max_lowering.get(hips, 0.0) <= 0.02 * character
    text = lattice.spacewarp.report
    assert "feet planted" in text
    # Revert gives the legs back with everything else.
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    _, refs = _leg_refs(lattice)
    np.testing.assert_allclose(_world(bpy, refs, frame_range), source, atol=1e-5)


def _knee_angles(hip, knee, ankle):
    a, b = hip - knee, ankle - knee
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def _height(rig):
    from spacewarp_addon.scene.feet.legs import character_height

    return character_height(rig)


def test_an_undeformed_lattice_with_feet_planted_changes_nothing(empty_scene):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef

    rig = _import(bpy, WALK, (2, 121))
    lattice = _build(bpy, [f"{rig.name}:Hips"])
    _, refs = _leg_refs(lattice)
    before = [len(fc.keyframe_points) for fc in ControlRef(rig.name, "Hips").transform_fcurves()]
    values = {
        (fc.data_path, fc.array_index): [k.co[1] for k in fc.keyframe_points]
        for ref in refs
        for fc in ref.transform_fcurves()
    }
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    after = {
        (fc.data_path, fc.array_index): [k.co[1] for k in fc.keyframe_points]
        for ref in refs
        for fc in ref.transform_fcurves()
    }
    assert after == values
    assert [
        len(fc.keyframe_points) for fc in ControlRef(rig.name, "Hips").transform_fcurves()
    ] == before


def test_ik_feet_stay_planted_under_an_animated_lattice(rigify_steps):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.feet.plants import plant_setup_of

    rig = rigify_steps
    scene = bpy.context.scene
    frame_range = range(scene.frame_start, scene.frame_end + 1)
    feet = [ControlRef(rig.name, f"foot_ik.{s}") for s in "LR"]
    slides, largest = {}, {}
    for plants in (False, True):
        lattice = _build(
            bpy, [f"{rig.name}:{b}" for b in ("torso", "foot_ik.L", "foot_ik.R")], plants=plants
        )
        assert {f.control for f in plant_setup_of(lattice).ik_feet} == {"foot_ik.L", "foot_ik.R"}
        assert plant_setup_of(lattice).legs == []  # its FK/ORG/DEF chains are not the feet
        source = _world(bpy, feet, frame_range)[..., :3, 3]
        # The lattice's points drift 0.4 m sideways over the range.
        data = lattice.data
        for frame, shift in ((scene.frame_start, 0.0), (scene.frame_end, 0.4)):
            for i, point in enumerate(data.points):
                point.co_deform = (point.co[0] + shift / lattice.scale[0], *point.co[1:])
                data.keyframe_insert(f"points[{i}].co_deform", frame=frame)
        assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
        baked = _world(bpy, feet, frame_range)[..., :3, 3]
        # Where the source's feet stand still (hand-keyed plants), all within contacts.
        still = [np.linalg.norm(np.gradient(source[:, i], axis=0), axis=1) < 1e-6 for i in (0, 1)]
        contacts = [_contact_mask(lattice, f.label, frame_range) for f in feet]
        for s, c in zip(still, contacts, strict=True):
            assert s.sum() >= 15 and not (s & ~c).any()
        slides[plants] = max(_slide(baked[:, i], m) for i, m in enumerate(still))
        speeds = [np.linalg.norm(np.gradient(baked[:, i], axis=0), axis=1) for i in (0, 1)]
        largest[plants] = max(float(v[m].max()) for v, m in zip(speeds, still, strict=True))
        if not plants:
            assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
            bpy.data.objects.remove(lattice)
    assert slides[False] > 0.005  # 8 mm a frame dragged sideways
    assert slides[True] < 0.0002 and largest[True] < 0.0005  # the goals: 0.2 mm mean, 0.5 max


def test_the_preview_shows_the_planted_legs_the_bake_writes(empty_scene):
    import bpy

    rig = _import(bpy, WALK, (2, 121))
    lattice = _build(bpy, [f"{rig.name}:Hips"], resolution=(3, 3, 3))
    _, refs = _leg_refs(lattice)
    factors = np.ones(3)
    factors[1] = 1.15
    scale_lattice(lattice, factors)
    frames = (10, 60, 100)
    lattice.spacewarp.preview = True
    shown = [world_at(bpy, f, refs) for f in frames]
    lattice.spacewarp.preview = False
    source = [world_at(bpy, f, refs) for f in frames]
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    baked = [world_at(bpy, f, refs) for f in frames]
    for p, b in zip(shown, baked, strict=True):
        np.testing.assert_allclose(p, b, atol=1e-4)
    assert max(np.abs(p - s).max() for s, p in zip(source, shown, strict=True)) > 1e-2


def test_rigify_legs_stretched_beyond_reach_are_warned_and_still_feet_are_not(rigify_steps):
    import bpy

    from spacewarp_addon.kernel.overlay import BEYOND
    from spacewarp_addon.scene.diagnostics.skate_risks import footskate

    rig = rigify_steps
    names = ("torso", "foot_ik.L", "foot_ik.R", "hand_ik.L", "hand_ik.R")
    lattice = _build(bpy, [f"{rig.name}:{b}" for b in names])

    def beyond():
        risks = footskate(bpy.context, lattice)["risks"]
        assert not [r for r in risks if r["kind"] == "slide" and r["severity"].any()]
        return {
            r["control"]: int((r["severity"] == BEYOND).sum())
            for r in risks
            if r["kind"] == "overreach"
        }

    feet = {f"{rig.name}:foot_ik.L", f"{rig.name}:foot_ik.R"}
    before = beyond()
    assert feet <= set(before) and not any(before.values())  # the chains Rigify's IK solves
    scale_lattice(lattice, [1.0, 1.0, 1.6])  # 1.6x taller: the torso far above the feet
    after = beyond()
    assert all(after[f] > 10 for f in feet)


def test_feet_are_found_whatever_the_bones_are_called(empty_scene):
    import bpy

    import addon_utils

    from spacewarp_addon.scene.feet.legs import find_legs

    # Rigify's metarig (ORG-style names, a heel bone beside the toe).
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_basic_human_metarig_add()
    metarig = bpy.context.active_object
    legs = sorted((leg.thigh, leg.shin, leg.foot) for leg in find_legs(metarig))
    assert legs == [("thigh.L", "shin.L", "foot.L"), ("thigh.R", "shin.R", "foot.R")]
    # A mocap skeleton whose bones are renamed to mean nothing.
    rig = _import(bpy, WALK, (2, 30))
    for i, bone in enumerate(rig.data.bones):
        bone.name = f"joint{i:02d}"
    found = find_legs(rig)
    assert len(found) == 2
    for leg in found:
        bones = rig.data.bones
        assert bones[leg.foot].parent.name == leg.shin and bones[leg.shin].parent.name == leg.thigh
        assert bones[leg.foot].children  # the toe below the foot
    # A skeleton imported lying down (a Z-up BVH read as Y-up) has no ground.
    rig.rotation_euler = (np.pi / 2, 0.0, 0.0)
    bpy.context.view_layer.update()
    assert find_legs(rig) == []
