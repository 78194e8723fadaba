"""Live preview in real Blender: it follows frames and lattice edits, never
touches F-curves, and always leaves the source (or baked) state behind."""

import numpy as np
import pytest
from conftest import PanelRecorder
from scenes import (
    armature_in_edit_mode,
    bend_lattice,
    chain_armature,
    fcurve_snapshot,
    keyed_empty,
    source_samples,
    world_at,
    world_now,
)

from spacewarp_addon.kernel import warp_matrices
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

pytestmark = pytest.mark.blender


def _scene(bpy):
    rng = np.random.default_rng(60)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    rig = chain_armature(bpy, "Rig", rng)
    prop = keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (40, (2, 1, 0.5), (0.3, 0.2, 1.0))])
    prop.rotation_euler = (0.3, 0.2, 1.0)  # keyed channels; scale stays static
    assert bpy.ops.spacewarp.build_lattice(controls="Rig:bone1;Rig:bone2;Prop") == {"FINISHED"}
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    return rig, prop, lattice


def _expected(bpy, lattice, frame_index):
    samples = source_samples(lattice)
    kernel = kernel_lattice(lattice, bpy.context.evaluated_depsgraph_get(), interpolation="BEZIER")
    return warp_matrices(kernel, samples.world_matrices()[frame_index]).matrices


def _assert_close(actual, expected, diagonal):
    np.testing.assert_allclose(actual[:, :3, 3], expected[:, :3, 3], atol=1e-4 * diagonal)
    np.testing.assert_allclose(actual[:, :3, :3], expected[:, :3, :3], atol=1e-4)


def test_preview_follows_frames_and_edits_and_turns_off_cleanly(empty_scene):
    import bpy

    rig, prop, lattice = _scene(bpy)
    samples = source_samples(lattice)
    refs, source = samples.controls, samples.world_matrices()
    curves = {ob.name: fcurve_snapshot(ob) for ob in (rig, prop)}
    diagonal = kernel_lattice(lattice).diagonal
    bend_lattice(lattice, np.random.default_rng(61), amount=0.3)
    lattice.spacewarp.preview = True
    for frame in (1, 17, 40):
        _assert_close(world_at(bpy, frame, refs), _expected(bpy, lattice, frame - 1), diagonal)
    # An edit of the points, then a move of the lattice object, at the current frame.
    bend_lattice(lattice, np.random.default_rng(62), amount=0.3)
    bpy.context.view_layer.update()
    _assert_close(world_now(bpy, refs), _expected(bpy, lattice, 39), diagonal)
    lattice.location = np.array(lattice.location) + [0.2, 0.0, -0.1]
    bpy.context.view_layer.update()
    _assert_close(world_at(bpy, 25, refs), _expected(bpy, lattice, 24), diagonal)
    # The F-curves never changed.
    for ob in (rig, prop):
        assert fcurve_snapshot(ob).keys() == curves[ob.name].keys()
        for key, keys in curves[ob.name].items():
            np.testing.assert_array_equal(fcurve_snapshot(ob)[key], keys)
    lattice.spacewarp.preview = False
    for frame in (1, 25, 40):
        np.testing.assert_allclose(world_at(bpy, frame, refs), source[frame - 1], atol=1e-5)


def test_undo_with_preview_on_returns_to_a_consistent_state(empty_scene):
    import bpy

    _, _, lattice = _scene(bpy)
    samples = source_samples(lattice)
    refs, source = samples.controls, samples.world_matrices()
    diagonal = kernel_lattice(lattice).diagonal
    lattice.spacewarp.preview = True
    name = lattice.name
    bpy.ops.ed.undo_push(message="preview on")
    bend_lattice(lattice, np.random.default_rng(63), amount=0.3)
    bpy.ops.ed.undo_push(message="bent")
    bpy.ops.ed.undo()
    lattice = bpy.data.objects[name]
    # Undone to the unbent lattice: the preview shows the identity warp.
    _assert_close(world_at(bpy, 12, refs), source[11], diagonal)
    bend_lattice(lattice, np.random.default_rng(64), amount=0.3)
    bpy.context.view_layer.update()
    _assert_close(world_at(bpy, 30, refs), _expected(bpy, lattice, 29), diagonal)
    lattice.spacewarp.preview = False
    np.testing.assert_allclose(world_at(bpy, 30, refs), source[29], atol=1e-5)


def test_saving_with_preview_on_saves_the_source_and_reopening_resumes(empty_scene, tmp_path):
    import bpy

    from spacewarp_addon.scene.capture.samples import capture

    _, _, lattice = _scene(bpy)
    samples = source_samples(lattice)
    refs, source = samples.controls, samples.world_matrices()
    diagonal = kernel_lattice(lattice).diagonal
    bend_lattice(lattice, np.random.default_rng(65), amount=0.3)
    lattice.spacewarp.preview = True
    bpy.context.scene.frame_set(20)
    path = str(tmp_path / "preview.blend")
    name = lattice.name
    bpy.ops.wm.save_as_mainfile(filepath=path)
    # Still previewing after the save.
    _assert_close(world_now(bpy, refs), _expected(bpy, lattice, 19), diagonal)
    bpy.ops.wm.open_mainfile(filepath=path)
    lattice = bpy.data.objects[name]
    assert lattice.spacewarp.preview
    _assert_close(world_at(bpy, 20, refs), _expected(bpy, lattice, 19), diagonal)
    # What was saved is the source: with the preview off, the source motion.
    lattice.spacewarp.preview = False
    np.testing.assert_allclose(
        capture(bpy.context, refs, samples.frames).world_matrices(), source, atol=1e-5
    )


def test_bake_with_preview_on_bakes_the_warp_not_a_compound(empty_scene):
    import bpy

    from scenes import assert_bake_matches_warp

    _, _, lattice = _scene(bpy)
    bend_lattice(lattice, np.random.default_rng(66), amount=0.3)
    lattice.spacewarp.preview = True
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    lattice.spacewarp.preview = False
    assert_bake_matches_warp(bpy, lattice)


def test_warning_geometry_and_warnings_of_a_stretched_warp(empty_scene):
    import bpy

    from spacewarp_addon.kernel import StretchThresholds
    from spacewarp_addon.kernel.overlay import BEYOND, DEFAULT_COLORS
    from spacewarp_addon.scene.diagnostics.warnings import warning_geometry, warnings
    from spacewarp_addon.scene.lattice.lattice_object import write_points

    _, _, lattice = _scene(bpy)
    samples = source_samples(lattice)
    rest = kernel_lattice(lattice)
    thresholds = StretchThresholds()
    assert warnings(bpy.context, lattice, thresholds) == {}
    # Stretch the whole cage 2.5 times along its first axis.
    center = rest.box_center
    axis = rest.matrix_world[:3, 0] / np.linalg.norm(rest.matrix_world[:3, 0])
    points = rest.rest_points + 1.5 * ((rest.rest_points - center) @ axis)[..., None] * axis
    write_points(lattice, rest.with_points(points))
    found = warnings(bpy.context, lattice, thresholds)
    assert found["stretch"][0] == 1 and found["stretch"][-1] == 40
    cells, paths, _ = warning_geometry(bpy.context, lattice, thresholds)
    assert (cells.line_colors == DEFAULT_COLORS[BEYOND]).all()
    frames, controls = len(samples.frames), len(samples.controls)
    assert paths.point_positions.shape == (frames * controls, 3)
    assert paths.lines.shape == (2 * controls * (frames - 1), 2)
    # Cached until the lattice changes.
    assert warning_geometry(bpy.context, lattice, thresholds)[0] is cells


def test_panel_offers_the_preview_and_the_warnings(empty_scene):
    import bpy

    _, _, lattice = _scene(bpy)
    bpy.context.view_layer.objects.active = lattice
    panel = PanelRecorder()
    bpy.types.VIEW3D_PT_spacewarp.draw(panel, bpy.context)
    assert ("prop", "preview") in panel.calls
    assert ("label", "No warnings: no cell stretches, shrinks or folds") in panel.calls


def test_select_control_selects_the_bone_or_object(empty_scene):
    import bpy

    rig, prop, _ = _scene(bpy)
    assert bpy.ops.spacewarp.select_control(control="Prop") == {"FINISHED"}
    assert prop.select_get()
    from spacewarp_addon.scene.blender import compat

    compat.set_bone_selected(rig.pose.bones["bone1"], False)
    assert bpy.ops.spacewarp.select_control(control="Rig:bone1") == {"FINISHED"}
    assert compat.is_bone_selected(rig.pose.bones["bone1"])
    import pytest

    with pytest.raises(RuntimeError, match="no bone 'nope'"):
        bpy.ops.spacewarp.select_control(control="Rig:nope")


def test_save_and_load_preset_between_clips_of_different_size(empty_scene, tmp_path):
    import bpy

    from spacewarp_addon.kernel.preset import Preset

    _, _, lattice = _scene(bpy)
    bend_lattice(lattice, np.random.default_rng(70), amount=0.3)
    path = str(tmp_path / "warp.json")
    assert bpy.ops.spacewarp.save_preset(filepath=path, lattice=lattice.name) == {"FINISHED"}
    preset = Preset.from_json(open(path).read())
    assert preset.resolution == (4, 4, 4) and not preset.animated
    # A second, bigger and longer clip gets the same relative warp.
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.frame_end = 90
    keyed_empty(bpy, "Big", [(1, (0, 0, 0), (0, 0, 0)), (90, (20, 8, 3), (1.0, 0.0, 0.5))])
    assert bpy.ops.spacewarp.build_lattice(controls="Big") == {"FINISHED"}
    other = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    assert bpy.ops.spacewarp.load_preset(filepath=path, lattice=other.name) == {"FINISHED"}
    np.testing.assert_allclose(
        Preset.from_lattices([kernel_lattice(other)], [0.0], "BEZIER", 0.1, "WORLD").offsets,
        preset.offsets,
        atol=1e-6,
    )
    # A malformed preset changes nothing and says which field is wrong.
    (tmp_path / "bad.json").write_text('{"format": "spacewarp-preset", "version": 1}')
    before = kernel_lattice(other).points.copy()
    import pytest

    with pytest.raises(RuntimeError, match="'resolution': missing"):
        bpy.ops.spacewarp.load_preset(filepath=str(tmp_path / "bad.json"), lattice=other.name)
    np.testing.assert_array_equal(kernel_lattice(other).points, before)


def _leg(bpy, rng):
    """A two-bone leg (hip at 1 m) with an IK constraint on the shin that follows
    an unparented ``foot_ik`` control, walked back and forth."""
    ob, data = armature_in_edit_mode(bpy, "Leg")
    thigh = data.edit_bones.new("thigh")
    thigh.head, thigh.tail = (0, 0, 1.0), (0, 0.05, 0.5)
    shin = data.edit_bones.new("shin")
    shin.head, shin.tail = (0, 0.05, 0.5), (0, 0, 0.05)
    shin.parent, shin.use_connect = thigh, True
    foot = data.edit_bones.new("foot_ik")
    foot.head, foot.tail = (0, 0, 0.15), (0, -0.1, 0.15)
    bpy.ops.object.mode_set(mode="OBJECT")
    ik = ob.pose.bones["shin"].constraints.new("IK")
    ik.target, ik.subtarget, ik.chain_count = ob, "foot_ik", 2
    for frame, y in ((1, -0.2), (20, 0.2), (40, -0.2)):
        ob.pose.bones["foot_ik"].location = (0, y, 0)
        ob.pose.bones["foot_ik"].keyframe_insert("location", frame=frame)
    return ob


def test_ik_over_reach_is_warned(empty_scene):
    import bpy

    from spacewarp_addon.kernel import StretchThresholds
    from spacewarp_addon.scene.diagnostics.warnings import warning_geometry, warnings
    from spacewarp_addon.scene.lattice.lattice_object import write_points

    bpy.context.scene.frame_end = 40
    _leg(bpy, np.random.default_rng(80))
    assert bpy.ops.spacewarp.build_lattice(controls="Leg:foot_ik") == {"FINISHED"}
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    thresholds = StretchThresholds()
    assert "overreach" not in warnings(bpy.context, lattice, thresholds)
    rest = kernel_lattice(lattice)
    down = np.zeros(rest.points.shape)
    low = rest.rest_points[..., 2] < rest.box_center[2]
    down[low] = [0, 0, -0.3]  # the floor drops under the foot; the hip above stays
    write_points(lattice, rest.with_displacements(down))
    found = warnings(bpy.context, lattice, thresholds)
    assert found["overreach"] == list(range(1, 41))  # a 0.95 m leg, the target 1.15 m away
    risks = warning_geometry(bpy.context, lattice, thresholds)[2]
    assert len(risks.point_positions) == 40


def test_fk_feet_sliding_under_a_warped_root_are_warned_unless_planted(empty_scene):
    import bpy

    from conftest import ROOT

    from spacewarp_addon.kernel import StretchThresholds
    from spacewarp_addon.scene.diagnostics.warnings import warnings
    from spacewarp_addon.scene.lattice.lattice_object import write_points

    bpy.ops.import_anim.bvh(filepath=str(ROOT / "tests" / "data" / "cmu_12_03_walk.bvh"))
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 2, 200
    assert bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:Hips") == {"FINISHED"}
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    thresholds = StretchThresholds(shrink=0.1, stretch=10.0)  # stretch itself not warned
    assert "slide" not in warnings(bpy.context, lattice, thresholds)
    rest = kernel_lattice(lattice)
    center = rest.box_center
    stretched = (rest.rest_points - center) * [1.0, 1.3, 1.0] + center  # along the walk
    write_points(lattice, rest.with_points(stretched))
    # Kept planted (the default), they do not slide: no warning.
    assert lattice.spacewarp.plants
    assert "slide" not in warnings(bpy.context, lattice, thresholds)
    lattice.spacewarp.plants = False
    slide = warnings(bpy.context, lattice, thresholds)["slide"]
    assert len(slide) > 20  # the feet's plants


def test_disabling_the_addon_with_preview_on_leaves_the_source(empty_scene, addon):
    import bpy

    import addon_utils
    from conftest import ADDON_MODULE

    _, _, lattice = _scene(bpy)
    samples = source_samples(lattice)
    refs, source = samples.controls, samples.world_matrices()
    bend_lattice(lattice, np.random.default_rng(95), amount=0.3)
    lattice.spacewarp.preview = True
    bpy.context.scene.frame_set(15)
    assert not np.allclose(world_now(bpy, refs), source[14], atol=1e-4)
    addon_utils.disable(ADDON_MODULE, default_set=True)
    try:
        np.testing.assert_allclose(world_at(bpy, 15, refs), source[14], atol=1e-5)
    finally:
        addon_utils.enable(ADDON_MODULE, default_set=True)


def test_preview_sets_unlocked_components_and_keeps_locked_ones(empty_scene):
    import bpy

    from spacewarp_addon.scene.solve.warp import Solver

    rig, _, lattice = _scene(bpy)
    pb = rig.pose.bones["bone1"]
    pb.lock_location[1] = True
    bpy.context.scene.frame_set(17)
    source_location = np.array(pb.location)
    bend_lattice(lattice, np.random.default_rng(63), amount=0.3)
    lattice.spacewarp.preview = True
    bpy.context.view_layer.update()
    samples = source_samples(lattice)
    targets = _expected(bpy, lattice, 16)[None]
    (solution,) = [s for s in Solver(samples).solve(targets, [16]) if s.ref.bone_name == "bone1"]
    previewed = np.array(pb.location)
    assert previewed[1] == source_location[1]
    assert np.abs(previewed[[0, 2]] - source_location[[0, 2]]).min() > 1e-5
    np.testing.assert_allclose(previewed, solution.channels.location[0], atol=1e-5)
    lattice.spacewarp.preview = False
    np.testing.assert_allclose(np.array(pb.location), source_location, atol=1e-6)


def test_warped_paths_follow_the_lattices_outside_mode(empty_scene):
    import bpy

    from spacewarp_addon.kernel import StretchThresholds
    from spacewarp_addon.scene.diagnostics.warnings import warning_geometry
    from spacewarp_addon.scene.session import warp_of

    _, _, lattice = _scene(bpy)
    rest = bend_lattice(lattice, np.random.default_rng(64), amount=0.3)
    # Half the motion outside the box, where the outside modes differ.
    axis = rest.matrix_world[:3, 0] / np.linalg.norm(rest.matrix_world[:3, 0])
    lattice.location = np.array(lattice.location) + 0.5 * rest.box_size[0] * axis
    dots = {}
    for mode in ("CLAMP", "FALLOFF"):
        lattice.spacewarp.outside = mode
        bpy.context.view_layer.update()
        _, paths, _ = warning_geometry(bpy.context, lattice, StretchThresholds())
        warp = warp_of(bpy.context, lattice)
        expected = np.stack([s.target[:, :3, 3] for s in warp.controls], axis=1)
        np.testing.assert_allclose(paths.point_positions, expected.reshape(-1, 3), atol=1e-9)
        dots[mode] = paths.point_positions
    assert np.abs(dots["CLAMP"] - dots["FALLOFF"]).max() > 1e-3 * rest.diagonal


def test_channel_writes_set_bones_in_bulk_keep_masked_components_and_see_moves(empty_scene):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.preview._channel_writes import ChannelWrites

    rig = chain_armature(bpy, "Rig", np.random.default_rng(3))
    prop = keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0))])
    bpy.context.scene.frame_set(1)
    bones = [ControlRef("Rig", "bone1"), ControlRef("Rig", "bone2")]
    before = [tuple(rig.pose.bones[r.bone_name].location) for r in bones]
    moved_to = np.array([[[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]])
    writes = ChannelWrites(
        [
            (bones[0], [("location", moved_to[:, 0], np.array([True, False, True]))]),
            (bones[1], [("location", moved_to[:, 1], np.ones(3, bool))]),
            (ControlRef("Prop"), [("location", moved_to[:, 0], np.array([False, True, False]))]),
        ]
    )
    writes.apply(1)
    one, two = (tuple(rig.pose.bones[r.bone_name].location) for r in bones)
    np.testing.assert_allclose(one, [1.0, before[0][1], 3.0], rtol=1e-7)  # y kept
    np.testing.assert_allclose(two, [4.0, 5.0, 6.0], rtol=1e-7)
    np.testing.assert_allclose(prop.location, [0.0, 2.0, 0.0], rtol=1e-7)
    # The depsgraph sees the bulk write: the bone's pose matrix follows it.
    bpy.context.view_layer.update()
    rest = np.array(rig.data.bones["bone2"].matrix_local)
    parent = np.array(rig.pose.bones["bone1"].matrix) @ np.linalg.inv(
        np.array(rig.data.bones["bone1"].matrix_local)
    )
    expected = (parent @ rest)[:3, :3] @ np.array([4.0, 5.0, 6.0]) + (parent @ rest)[:3, 3]
    np.testing.assert_allclose(np.array(rig.pose.bones["bone2"].matrix)[:3, 3], expected, atol=1e-5)
    assert writes.moved() == []
    rig.pose.bones["bone2"].location.x += 0.01  # the animator drags a bone
    prop.location.z += 0.01
    assert writes.moved() == [bones[1], ControlRef("Prop")]


def test_preview_of_bones_in_several_rotation_modes_plays_the_warp(empty_scene):
    """Controls in different Euler orders and in quaternions, warped over the
    whole range at once (as scrubbing reads it), each land where the warp puts
    them; the source comes back when the preview is off."""
    import bpy

    rng = np.random.default_rng(64)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    euler = chain_armature(bpy, "Euler", rng, rotation_mode="ZXY")
    euler.pose.bones["bone2"].rotation_mode = "YXZ"  # the same curves, another order
    quaternion = chain_armature(bpy, "Quat", rng)
    quaternion.location = (0.5, -1.0, 0.2)
    labels = [f"{ob.name}:bone{i}" for ob in (euler, quaternion) for i in range(3)]
    assert bpy.ops.spacewarp.build_lattice(controls=";".join(labels)) == {"FINISHED"}
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    samples = source_samples(lattice)
    refs, source = samples.controls, samples.world_matrices()
    diagonal = kernel_lattice(lattice).diagonal
    bend_lattice(lattice, np.random.default_rng(65), amount=0.3)
    lattice.spacewarp.preview = True
    for frame in (3, 21, 38):
        _assert_close(world_at(bpy, frame, refs), _expected(bpy, lattice, frame - 1), diagonal)
    lattice.spacewarp.preview = False
    for frame in (3, 38):
        np.testing.assert_allclose(world_at(bpy, frame, refs), source[frame - 1], atol=1e-5)
