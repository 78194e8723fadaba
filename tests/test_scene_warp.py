"""Warping real rigs in real Blender: capture, lattice object, parent inverse, bake."""

import numpy as np
import pytest
from conftest import ROOT
from scenes import (
    RIGIFY_CONTROLS,
    RIGIFY_FK_ARM,
    assert_bake_matches_warp,
    bend_lattice,
    bezier_targets,
    chain_armature,
    fcurve_snapshot,
    keyed_empty,
    source_samples,
)

from spacewarp_addon.scene.blender import compat
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

pytestmark = pytest.mark.blender


def _latest_lattice(bpy):
    lattices = [ob for ob in bpy.data.objects if ob.type == "LATTICE" and ob.spacewarp.is_warp]
    return lattices[-1]


def _build(bpy, controls, **options):
    result = bpy.ops.spacewarp.build_lattice(controls=";".join(controls), **options)
    assert result == {"FINISHED"}
    return _latest_lattice(bpy)


def test_rigify_walk_ik_torso_and_fk_arm(rigify_walk):
    import bpy

    rig = rigify_walk
    controls = [f"rig:{name}" for name in (*RIGIFY_CONTROLS, *RIGIFY_FK_ARM)]
    lattice = _build(bpy, controls)
    settings = lattice.spacewarp
    assert all(c.label.startswith("rig:") for c in settings.controls)
    assert (settings.frame_start, settings.frame_end) == (1, 49)
    # Every control, every frame, inside the built box.
    samples = source_samples(lattice)
    kernel = kernel_lattice(lattice)
    assert (kernel.outside_distance(samples.world_matrices()[..., :3, 3].reshape(-1, 3)) == 0).all()
    untouched = {
        key: keys
        for key, keys in fcurve_snapshot(rig).items()
        if not any(f'"{name}"' in key[0] for name in (*RIGIFY_CONTROLS, *RIGIFY_FK_ARM))
    }
    bend_lattice(lattice, np.random.default_rng(1), amount=0.25)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)
    after = fcurve_snapshot(rig)
    for key, keys in untouched.items():
        np.testing.assert_array_equal(after[key], keys)
    assert "rig:torso" in settings.report


def test_controls_below_bones_that_follow_other_controls_are_corrected(rigify_walk):
    """Rigify's head and FK arm hang below the torso through spine bones whose
    Copy Transforms follow the chest: the hierarchy alone does not predict them,
    so the bake must look at what Blender evaluates and correct it."""
    import bpy

    controls = [f"rig:{n}" for n in ("torso", "chest", "head", "upper_arm_fk.L", "hand_ik.R")]
    lattice = _build(bpy, controls)
    bend_lattice(lattice, np.random.default_rng(4), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)


def test_channels_only_solve_and_its_measured_changes_agree_with_the_full_one(rigify_walk):
    """The live preview's solve (channels only, no achieved poses) gives the
    bake's channels bit for bit, over the range and at one frame, on a rig with
    locked, connected and constraint-driven controls; the changes it measures
    per control are those of its channels."""
    import dataclasses

    import bpy

    from spacewarp_addon.scene.solve.warp import ChangeSize, Solver, changed_masks

    controls = [f"rig:{name}" for name in (*RIGIFY_CONTROLS, *RIGIFY_FK_ARM)]
    lattice = _build(bpy, controls)
    bend_lattice(lattice, np.random.default_rng(7), amount=0.3)
    samples, targets = bezier_targets(lattice)
    solver = Solver(samples)
    for frames, rows in ((None, slice(None)), ([20], [20])):
        full = solver.solve(targets[rows], frames)
        lean = solver.solve(targets[rows], frames, achieved=False)
        assert all(s.achieved is not None for s in full)
        for a, b in zip(full, lean, strict=True):
            np.testing.assert_array_equal(a.channels.components(), b.channels.components())
            assert b.achieved is None or not b.ref.is_bone
            measured = ChangeSize.between(b.channels, b.original)
            np.testing.assert_array_equal(b.change_size.change, measured.change)
        masks = changed_masks(lean)
        assert any(m.any() for m in masks)
        for s, mask in zip(lean, masks, strict=True):
            unmeasured = dataclasses.replace(s, change_size=None)
            np.testing.assert_array_equal(mask, changed_masks([unmeasured])[0])


def test_undeformed_lattice_changes_no_key(rigify_walk):
    import bpy

    rig = rigify_walk
    before = fcurve_snapshot(rig)
    lattice = _build(bpy, [f"rig:{name}" for name in (*RIGIFY_CONTROLS, *RIGIFY_FK_ARM)])
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    after = fcurve_snapshot(rig)
    assert after.keys() == before.keys()
    for key, keys in before.items():
        np.testing.assert_allclose(after[key], keys, atol=1e-6)


def test_bvh_mocap_clip(empty_scene):
    import bpy

    bpy.ops.import_anim.bvh(filepath=str(ROOT / "tests" / "data" / "cmu_12_03_walk.bvh"))
    rig = bpy.context.active_object
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 2, 61  # frame 1 is a T-pose
    hips, foot = rig.pose.bones["Hips"], rig.pose.bones["LeftFoot"]
    assert hips.rotation_mode == "ZYX"
    # The warp itself on every bone given (the feet kept planted: tests/test_plants.py).
    controls = [f"{rig.name}:Hips", f"{rig.name}:LeftFoot", f"{rig.name}:RightUpLeg"]
    lattice = _build(bpy, controls, plants=False)
    assert {c.bone for c in lattice.spacewarp.controls} == {"Hips", "LeftFoot", "RightUpLeg"}
    bend_lattice(lattice, np.random.default_rng(2), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)
    assert foot.rotation_mode == "ZYX"


def test_two_armatures_and_an_empty_in_one_lattice(empty_scene):
    import bpy

    rng = np.random.default_rng(3)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 40
    a = chain_armature(bpy, "Alpha", rng, rotation_mode="QUATERNION")
    b = chain_armature(bpy, "Beta", rng, rotation_mode="ZXY")
    b.location = (3.0, 0.0, 0.0)
    keyed_empty(
        bpy, "Prop", [(1, (0, 0, 1), (0, 0, 0)), (40, (2, 1, 1.5), (1.0, 2.5, -0.5))], "YZX"
    )
    # Multi-object pose mode: both armatures' selected bones, plus the empty.
    for ob in (a, b):
        ob.select_set(True)
    bpy.context.view_layer.objects.active = a
    bpy.ops.object.mode_set(mode="POSE")
    for ob in (a, b):
        for pb in ob.pose.bones:
            compat.set_bone_selected(pb, pb.name in ("bone1", "bone2"))
    assert len(bpy.context.selected_pose_bones) == 4
    result = bpy.ops.spacewarp.build_lattice()
    bpy.ops.object.mode_set(mode="OBJECT")
    assert result == {"FINISHED"}
    lattice = _latest_lattice(bpy)
    result = bpy.ops.spacewarp.build_lattice(
        controls="Alpha:bone1;Alpha:bone2;Beta:bone1;Beta:bone2;Prop"
    )
    assert result == {"FINISHED"}
    lattice = _latest_lattice(bpy)
    assert len(lattice.spacewarp.controls) == 5
    bend_lattice(lattice, rng, amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)


def test_moved_rotated_scaled_armature(empty_scene):
    import bpy

    rng = np.random.default_rng(4)
    bpy.context.scene.frame_end = 40
    rig = chain_armature(bpy, "Rig", rng, rotation_mode="XZY")
    rig.location = (1.0, -2.0, 0.5)
    rig.rotation_euler = (0.3, -0.4, 1.2)
    rig.scale = (1.5, 1.5, 1.5)
    lattice = _build(bpy, ["Rig:bone0", "Rig:bone1", "Rig:bone2"], orientation="ARMATURE")
    axes = np.array(lattice.matrix_world)[:3, :3]
    axes /= np.linalg.norm(axes, axis=0)
    np.testing.assert_allclose(axes, np.array(rig.matrix_world.to_3x3().normalized()), atol=1e-6)
    bend_lattice(lattice, rng, amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)


def test_animated_lattice_points_and_transform_frame_by_frame(empty_scene):
    import bpy

    rng = np.random.default_rng(5)
    scene = bpy.context.scene
    scene.frame_end = 40
    chain_armature(bpy, "Rig", rng)
    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (40, (1, 2, 0.5), (0.5, 0.2, 2.0))])
    lattice = _build(bpy, ["Rig:bone1", "Prop"])
    rest = kernel_lattice(lattice)
    data = lattice.data
    for frame, amount in ((1, 0.0), (20, 0.35), (40, 0.1)):
        warped = rest.with_displacements(rng.uniform(-amount, amount, rest.points.shape))
        write_points(lattice, warped)
        for point in data.points:
            point.keyframe_insert("co_deform", frame=frame)
    lattice.keyframe_insert("location", frame=1)
    lattice.location = np.array(lattice.location) + [0.1, -0.05, 0.02]
    lattice.rotation_euler = (0.05, 0.0, -0.04)
    lattice.keyframe_insert("location", frame=40)
    lattice.keyframe_insert("rotation_euler", frame=40)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)


def test_lattice_shape_keys_and_hooks_are_used_as_blender_evaluates_them(empty_scene):
    import bpy

    rng = np.random.default_rng(10)
    bpy.context.scene.frame_end = 30
    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (30, (2, 1, 0.5), (0.4, 0.1, 1.2))])
    lattice = _build(bpy, ["Prop"], interpolation="BSPLINE")
    lattice.shape_key_add(name="Basis")
    key = lattice.shape_key_add(name="Bend")
    rest = kernel_lattice(lattice)
    cell = (rest.box_size / 3).min()
    moved = rest.with_displacements(rng.uniform(-0.3, 0.3, rest.points.shape) * cell)
    inverse = np.linalg.inv(np.array(lattice.matrix_world))
    local = moved.points @ inverse[:3, :3].T + inverse[:3, 3]
    key.data.foreach_set("co", local.transpose(2, 1, 0, 3).astype(np.float32).ravel())
    key.value = 0.0
    key.keyframe_insert("value", frame=1)
    key.value = 1.0
    key.keyframe_insert("value", frame=30)
    hook_target = keyed_empty(bpy, "Handle", [(1, (0, 0, 0), None), (30, (0.05, 0.1, 0.0), None)])
    hook = lattice.modifiers.new("Hook", "HOOK")
    hook.object = hook_target
    hook.vertex_indices_set([0, 1, 2])
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)


def test_settings_and_source_motion_are_saved_with_the_file(empty_scene, tmp_path):
    import bpy

    bpy.context.scene.frame_end = 30
    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (30, (2, 1, 0.5), (0.4, 0.1, 1.2))])
    lattice = _build(bpy, ["Prop"], resolution=(3, 4, 5), interpolation="CATMULL_ROM")
    bend_lattice(lattice, np.random.default_rng(12), amount=0.3)
    name = lattice.name
    path = str(tmp_path / "warp.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    lattice = bpy.data.objects[name]
    settings = lattice.spacewarp
    assert settings.is_warp and settings.interpolation == "CATMULL_ROM"
    assert tuple(settings.resolution) == (3, 4, 5)
    assert [c.label for c in settings.controls] == ["Prop"]
    assert lattice.data.interpolation_type_v == "KEY_CATMULL_ROM"
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)
    # A second bake after more edits starts again from the captured source.
    bend_lattice(lattice, np.random.default_rng(13), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)


def test_linear_interpolation_keeps_positions_continuous(empty_scene):
    import bpy

    bpy.context.scene.frame_end = 120
    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (120, (3, 0.2, 0.1), (0.3, 0.0, 1.0))])
    lattice = _build(bpy, ["Prop"], interpolation="LINEAR", resolution=(5, 4, 4))
    assert lattice.data.interpolation_type_u == "KEY_LINEAR"
    bend_lattice(lattice, np.random.default_rng(6), amount=0.4)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)
    prop = bpy.data.objects["Prop"]
    positions = []
    for frame in range(1, 121):
        bpy.context.scene.frame_set(frame)
        positions.append(np.array(prop.matrix_world.translation))
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    # Crossing cell faces: no jumps in the path, only in orientation.
    assert steps.max() < 3.0 * np.median(steps)


def test_keys_outside_the_range_nla_tracks_and_drivers_are_kept(empty_scene):
    import bpy

    scene = bpy.context.scene
    prop = keyed_empty(
        bpy,
        "Prop",
        [(f, (0.1 * f, np.sin(f / 5), 0.0), (0.0, 0.0, 0.05 * f)) for f in range(-10, 61, 5)],
    )
    # A driver on the scale, and an NLA track with another action.
    driver = prop.driver_add("scale", 2).driver
    driver.expression = "1.5"
    other = bpy.data.actions.new("Other")
    track = prop.animation_data.nla_tracks.new()
    track.strips.new("Other", 1, other)
    scene.frame_start, scene.frame_end = 10, 40
    before = fcurve_snapshot(prop)
    lattice = _build(bpy, ["Prop"])
    bend_lattice(lattice, np.random.default_rng(11), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)
    after = fcurve_snapshot(prop)
    for key, keys in before.items():
        outside = (keys[:, 0] < 10) | (keys[:, 0] > 40)
        kept = after[key][(after[key][:, 0] < 10) | (after[key][:, 0] > 40)]
        np.testing.assert_array_equal(kept, keys[outside])
        inside = after[key][(after[key][:, 0] >= 10) & (after[key][:, 0] <= 40)]
        assert len(inside) == 31  # a key on every frame of the range
    assert [d.data_path for d in prop.animation_data.drivers] == ["scale"]
    assert prop.animation_data.drivers[0].driver.expression == "1.5"
    assert len(prop.animation_data.nla_tracks) == 1
    assert prop.animation_data.nla_tracks[0].strips[0].action == other
    assert ("scale", 2) not in after


def test_locked_channels_and_connected_bones_are_kept_and_reported(rigify_walk):
    import bpy

    rig = rigify_walk
    rig.pose.bones["hand_ik.L"].lock_location[2] = True
    assert rig.pose.bones["forearm_fk.L"].bone.use_connect
    before = fcurve_snapshot(rig)
    controls = ["rig:hand_ik.L", "rig:forearm_fk.L", "rig:upper_arm_fk.L"]
    lattice = _build(bpy, controls)
    bend_lattice(lattice, np.random.default_rng(7), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    after = fcurve_snapshot(rig)
    locked = ('pose.bones["hand_ik.L"].location', 2)
    np.testing.assert_array_equal(after[locked], before[locked])
    assert ('pose.bones["forearm_fk.L"].location', 0) not in after
    report = lattice.spacewarp.report
    assert "location partly locked" in report
    assert "connected bone" in report


# -- bad input: a clear message, and nothing changed ----------------------------------


def _objects_state(bpy):
    return sorted(ob.name for ob in bpy.data.objects), {
        ob.name: fcurve_snapshot(ob) for ob in bpy.data.objects
    }


def _assert_unchanged(bpy, state):
    names, curves = state
    assert sorted(ob.name for ob in bpy.data.objects) == names
    for name, snapshot in curves.items():
        now = fcurve_snapshot(bpy.data.objects[name])
        assert now.keys() == snapshot.keys()
        for key in snapshot:
            np.testing.assert_array_equal(now[key], snapshot[key])


def test_nothing_selected(empty_scene):
    import bpy

    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), None), (10, (1, 0, 0), None)])
    state = _objects_state(bpy)
    with pytest.raises(RuntimeError, match="Nothing selected"):
        bpy.ops.spacewarp.build_lattice()
    _assert_unchanged(bpy, state)


def test_selection_without_animation(empty_scene):
    import bpy

    ob = bpy.data.objects.new("Still", None)
    bpy.context.scene.collection.objects.link(ob)
    ob.select_set(True)
    state = _objects_state(bpy)
    with pytest.raises(RuntimeError, match="do not move"):
        bpy.ops.spacewarp.build_lattice()
    _assert_unchanged(bpy, state)


@pytest.mark.parametrize(("start", "end"), [(5, 5), (10, 3)])
def test_one_frame_or_reversed_range(empty_scene, start, end):
    import bpy

    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), None), (10, (1, 0, 0), None)])
    state = _objects_state(bpy)
    with pytest.raises(RuntimeError, match="at least two frames"):
        bpy.ops.spacewarp.build_lattice(
            controls="Prop", use_scene_range=False, frame_start=start, frame_end=end
        )
    _assert_unchanged(bpy, state)


def test_unknown_control(empty_scene):
    import bpy

    chain_armature(bpy, "Rig", np.random.default_rng(8))
    with pytest.raises(RuntimeError, match="has no bone 'nope'"):
        bpy.ops.spacewarp.build_lattice(controls="Rig:nope")
    with pytest.raises(RuntimeError, match="no object called 'Ghost'"):
        bpy.ops.spacewarp.build_lattice(controls="Ghost")


def test_lattice_without_settings(empty_scene):
    import bpy

    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), None), (10, (1, 0, 0), None)])
    plain = bpy.data.objects.new("Plain", bpy.data.lattices.new("Plain"))
    bpy.context.scene.collection.objects.link(plain)
    state = _objects_state(bpy)
    with pytest.raises(RuntimeError, match="not a Spacewarp lattice"):
        bpy.ops.spacewarp.bake(lattice="Plain", mode="ALL_FRAMES")
    bpy.context.view_layer.objects.active = None
    with pytest.raises(RuntimeError, match="not a Spacewarp lattice"):
        bpy.ops.spacewarp.bake()
    _assert_unchanged(bpy, state)


def test_linked_data_is_refused(empty_scene, tmp_path):
    import bpy

    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), None), (10, (1, 0, 0), None)])
    library = str(tmp_path / "library.blend")
    bpy.ops.wm.save_as_mainfile(filepath=library)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(library, link=True) as (_, target):
        target.objects = ["Prop"]
    bpy.context.scene.collection.objects.link(target.objects[0])
    bpy.context.scene.frame_end = 10
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    lattice = _latest_lattice(bpy)
    bend_lattice(lattice, np.random.default_rng(9))
    state = _objects_state(bpy)
    with pytest.raises(RuntimeError, match="linked"):
        bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES")
    _assert_unchanged(bpy, state)


def test_controls_outside_the_lattice_are_reported(empty_scene):
    import bpy

    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), None), (10, (1, 0, 0), None)])
    bpy.context.scene.frame_end = 10
    lattice = _build(bpy, ["Prop"])
    lattice.location = np.array(lattice.location) + [0.8, 0.0, 0.0]  # leaves the first frames out
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert "outside the lattice: Prop" in lattice.spacewarp.report
