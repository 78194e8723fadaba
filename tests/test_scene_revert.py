"""Revert gives back the pose as well as the keys: bake -> revert -> bake is the
first bake again (keys and world matrices), for variations and for a bake
whose warp changes nothing too."""

import sys

import numpy as np
import pytest
from conftest import PRESET, WALK, batch
from scenes import bend_lattice, build_spacewarp, source_samples

pytestmark = pytest.mark.blender

WALK_CONTROLS = ("torso", "foot_ik.L", "foot_ik.R")


def _key_counts(rig) -> dict:
    from spacewarp_addon.scene.blender.actions import channelbag

    bag = channelbag(rig, create=False)
    return {(fc.data_path, fc.array_index): len(fc.keyframe_points) for fc in bag.fcurves}


def _world(bpy, rig, frames) -> np.ndarray:
    """(F, B, 4, 4) world matrices of every bone of ``rig`` at ``frames``."""
    scene = bpy.context.scene
    out = []
    for frame in frames:
        scene.frame_set(int(frame))
        out.append([np.array(rig.matrix_world @ pb.matrix) for pb in rig.pose.bones])
    return np.array(out)


def _pose(bpy, rig) -> dict:
    """Every pose bone's transform channel values at the first frame."""
    bpy.context.scene.frame_set(1)
    return {
        pb.name: np.concatenate(
            [pb.location, pb.rotation_quaternion, pb.rotation_euler, pb.rotation_axis_angle,
             pb.scale]
        )
        for pb in rig.pose.bones
    }  # fmt: skip


@pytest.mark.parametrize(
    ("scene", "mode", "simplify"),
    [("rigify_walk", "KEEP_KEYS", False), ("rigify_steps", "ALL_FRAMES", True)],
)
def test_bake_revert_bake_is_the_first_bake(request, scene, mode, simplify):
    import bpy

    rig = request.getfixturevalue(scene)
    options = {"mode": mode, "simplify": simplify}
    frames = range(1, 49, 3)
    pose = _pose(bpy, rig)
    before = _key_counts(rig)
    lattice = build_spacewarp(bpy, WALK_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(3), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, **options) == {"FINISHED"}
    first_keys, first_world = _key_counts(rig), _world(bpy, rig, frames)
    first_report = lattice.spacewarp.report  # keys and errors per control
    assert first_keys != before  # the bake added curves
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert _key_counts(rig) == before
    after = _pose(bpy, rig)
    for name, values in pose.items():
        np.testing.assert_allclose(after[name], values, atol=1e-6, err_msg=name)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, **options) == {"FINISHED"}
    assert _key_counts(rig) == first_keys
    assert lattice.spacewarp.report == first_report
    np.testing.assert_allclose(_world(bpy, rig, frames), first_world, atol=1e-6)


def _rest(lattice):
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

    rest = kernel_lattice(lattice)
    write_points(lattice, rest.with_points(rest.rest_points))


def test_revert_after_saving_and_reloading_gives_back_the_pose(rigify_walk, tmp_path):
    import bpy

    rig = rigify_walk
    frames = range(1, 49, 4)
    pose, world = _pose(bpy, rig), _world(bpy, rig, frames)
    lattice = build_spacewarp(bpy, WALK_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(4), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    path = str(tmp_path / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    rig = bpy.data.objects["rig"]
    assert bpy.ops.spacewarp.revert(lattice="Spacewarp") == {"FINISHED"}
    after = _pose(bpy, rig)
    for name, values in pose.items():
        np.testing.assert_allclose(after[name], values, atol=1e-6, err_msg=name)
    np.testing.assert_allclose(_world(bpy, rig, frames), world, atol=1e-6)


def test_a_bake_that_changes_nothing_after_a_revert_plays_the_source(rigify_walk):
    import bpy

    rig = rigify_walk
    frames = range(1, 49, 4)
    before, world = _key_counts(rig), _world(bpy, rig, frames)
    lattice = build_spacewarp(bpy, WALK_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(5), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    _rest(lattice)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    assert _key_counts(rig) == before
    np.testing.assert_allclose(_world(bpy, rig, frames), world, atol=1e-6)


def _variation(bpy, rig, lattice, frames):
    """Keys per curve and (F, B, 4, 4) world matrices of one variation (seed 8),
    and the pose with the source playing again after it."""
    from spacewarp_addon.scene.variations import make_variations

    (made,) = make_variations(bpy.context, lattice, 1, 8, 0.03)
    adt = rig.animation_data
    source, slot = adt.action, adt.action_slot
    pose = _pose(bpy, rig)
    adt.action = bpy.data.actions[made.actions[rig.name]]
    adt.action_slot = adt.action.slots[slot.identifier]
    keys, world = _key_counts(rig), _world(bpy, rig, frames)
    adt.action, adt.action_slot = source, slot
    return keys, world, pose


def test_variations_after_a_bake_and_revert_are_a_fresh_file_s(rigify_walk, rigify_walk_file):
    import bpy

    frames = range(1, 49, 4)
    pose = _pose(bpy, rigify_walk)
    lattice = build_spacewarp(bpy, WALK_CONTROLS)
    fresh = _variation(bpy, rigify_walk, lattice, frames)
    bpy.ops.wm.open_mainfile(filepath=rigify_walk_file)
    rig = bpy.data.objects["rig"]
    lattice = build_spacewarp(bpy, WALK_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(6), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    _rest(lattice)
    keys, world, after = _variation(bpy, rig, lattice, frames)
    assert keys == fresh[0]
    np.testing.assert_allclose(world, fresh[1], atol=1e-6)
    for name, values in pose.items():  # the source plays as before, both times
        np.testing.assert_allclose(after[name], values, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(fresh[2][name], values, atol=1e-6, err_msg=name)


def _child_of_flat_parent(bpy):
    """A keyed empty below an empty scaled (0, 1, 1), scene range 1..40."""
    from scenes import keyed_empty

    parent = bpy.data.objects.new("parent", None)
    bpy.context.scene.collection.objects.link(parent)
    parent.scale = (0.0, 1.0, 1.0)
    keys = [
        (1, (0, 0, 0), (0, 0, 0)),
        (20, (1, 1, 1), (0.3, 0.2, 0.5)),
        (40, (2, 0, 1), (0.5, 0, 1)),
    ]
    child = keyed_empty(bpy, "child", keys)
    child.parent = parent
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    return child


def test_a_control_below_a_flat_parent_is_refused(empty_scene):
    import bpy

    _child_of_flat_parent(bpy)
    objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match=r"'child' is flat at frame 1 .*scaled to 0"):
        bpy.ops.spacewarp.build_lattice(controls="child")
    assert len(bpy.data.objects) == objects


def test_a_warp_that_is_not_a_number_writes_nothing(empty_scene, monkeypatch, addon):

    import bpy

    from scenes import fcurve_snapshot

    child = _child_of_flat_parent(bpy)
    session = sys.modules[addon.__name__ + ".scene.session"]
    monkeypatch.setattr(session, "check_not_collapsed", lambda samples: None, raising=False)
    before, actions = fcurve_snapshot(child), len(bpy.data.actions)
    assert bpy.ops.spacewarp.build_lattice(controls="child") == {"FINISHED"}
    lattice = bpy.data.objects["Spacewarp"]
    bend_lattice(lattice, np.random.default_rng(7), amount=0.3)
    with pytest.raises(RuntimeError, match="Nothing baked: the warp of child is not a finite"):
        bpy.ops.spacewarp.bake(lattice=lattice.name)
    after = fcurve_snapshot(child)
    assert after.keys() == before.keys()
    for key, keys in before.items():
        np.testing.assert_array_equal(after[key], keys)
    assert len(bpy.data.actions) == actions and not len(lattice.spacewarp.sources)


def test_the_demo_preset_on_five_frames_of_a_longer_clip(tmp_path):
    # Keys outside the baked range: the affine bake must leave those curves be.
    out = tmp_path / "o.blend"
    result = batch(WALK, "--preset", PRESET, "--frames", "1:5", "-o", out)
    assert result.returncode == 0, result.stderr[-2000:]
    assert out.is_file()


def test_a_scene_range_shorter_than_its_action(rigify_walk):
    import bpy

    from scenes import assert_bake_matches_warp, scale_lattice

    from spacewarp_addon.scene.blender.actions import channelbag, key_values

    rig = rigify_walk
    bpy.context.scene.frame_end = 20  # the walk is keyed to frame 43
    bag = channelbag(rig, create=False)
    late = {(fc.data_path, fc.array_index): key_values(fc) for fc in bag.fcurves}
    lattice = build_spacewarp(bpy, WALK_CONTROLS)
    assert (lattice.spacewarp.frame_start, lattice.spacewarp.frame_end) == (1, 20)
    scale_lattice(lattice, (1.2, 1.2, 1.0))  # affine: the keys are mapped, not fitted
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice, position=1e-3, rotation=0.1)
    for fc in bag.fcurves:  # keys past the range stay as they were
        keys = late[(fc.data_path, fc.array_index)]
        after = key_values(fc)
        np.testing.assert_array_equal(after[after[:, 0] > 21], keys[keys[:, 0] > 21])


def _saved(bpy, path, make):
    bpy.ops.wm.read_homefile(use_empty=True)
    make()
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_the_batch_refuses_a_flat_parent_and_a_tiny_armature(empty_scene, tmp_path):
    import bpy

    flat = _saved(bpy, tmp_path / "flat.blend", lambda: _child_of_flat_parent(bpy))

    def tiny():
        bpy.ops.import_anim.bvh(filepath=str(WALK), update_scene_duration=True)
        bpy.context.active_object.scale = (1e-10,) * 3

    small = _saved(bpy, tmp_path / "tiny.blend", tiny)
    for path, args, message in (
        (flat, ("--controls", "child", "--preset", PRESET), "is flat at frame 1"),
        (small, ("--preset", PRESET, "--frames", "1:40"), "scale below 5e-09"),
    ):
        out = tmp_path / f"out_{path.stem}.blend"
        result = batch(path, *args, "-o", out)
        assert result.returncode == 2, result.stderr[-2000:]
        assert message in result.stderr and "Traceback" not in result.stderr
        assert not out.exists()


def _keyed_preset(rng, keys: int, resolution=(3, 3, 3)):
    from spacewarp_addon.kernel.preset import Preset

    times = np.linspace(0.0, 1.0, keys)
    offsets = rng.uniform(-0.05, 0.05, (keys, *resolution, 3))
    return Preset(resolution, "BEZIER", 0.1, "WORLD", times, offsets)


def _two_lattices(bpy, end=40):
    """Two Spacewarp lattices (3 x 3 x 3) around one keyed empty over frames 1..end."""
    from scenes import keyed_empty

    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, end
    keyed_empty(bpy, "prop", [(1, (0, 0, 0), (0, 0, 0)), (end, (3, 1, 2), (0.5, 0.2, 1.0))])
    made = []
    for _ in range(2):
        assert bpy.ops.spacewarp.build_lattice(controls="prop", resolution=(3, 3, 3)) == {
            "FINISHED"
        }
        made.append(next(ob for ob in bpy.data.objects if ob.type == "LATTICE" and ob not in made))
    return made


def _evaluated_points(bpy, ob, frames) -> np.ndarray:
    """(F, N, 3) the lattice's points as Blender evaluates them at ``frames``."""
    out = []
    for frame in frames:
        whole = int(np.floor(frame))
        bpy.context.scene.frame_set(whole, subframe=float(frame - whole))
        data = ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
        flat = np.empty(3 * len(data.points), np.float32)
        data.points.foreach_get("co_deform", flat)
        out.append(flat.reshape(-1, 3))
    return np.array(out)


def test_a_keyed_preset_keys_the_lattice_as_key_by_key_insertion_did(empty_scene):
    import bpy

    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points
    from spacewarp_addon.scene.lattice.presets import apply_preset

    bulk, reference = _two_lattices(bpy)
    preset = _keyed_preset(np.random.default_rng(9), 7)
    apply_preset(bulk, preset)
    # What applying did before: the points written and keyed one key at a time.
    rest = kernel_lattice(reference)
    rest = rest.with_points(rest.rest_points)
    for time in preset.times:
        write_points(reference, preset.applied(rest, time))
        for point in reference.data.points:
            point.keyframe_insert("co_deform", frame=1 + time * 39)
    frames = np.linspace(1, 40, 53)  # keys, between keys, fractions of frames
    np.testing.assert_allclose(
        _evaluated_points(bpy, bulk, frames), _evaluated_points(bpy, reference, frames), atol=1e-6
    )


def test_preset_keys_that_blender_would_merge_are_refused(empty_scene):
    import bpy

    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.scene.lattice.presets import apply_preset

    lattice, _ = _two_lattices(bpy, end=8)
    before = _evaluated_points(bpy, lattice, [1])
    preset = _keyed_preset(np.random.default_rng(10), 1000)  # the most a preset holds
    with pytest.raises(InputError, match=r"keys 0 and 1 .*fall 0\.00701 frames apart"):
        apply_preset(lattice, preset)
    assert lattice.data.animation_data is None
    np.testing.assert_array_equal(_evaluated_points(bpy, lattice, [1]), before)


def test_a_lattice_over_blender_s_point_limit_is_refused_before_building(empty_scene):
    import bpy

    from scenes import keyed_empty

    keyed_empty(bpy, "prop", [(1, (0, 0, 0), None), (20, (1, 1, 1), None)])
    with pytest.raises(RuntimeError, match="32 x 32 x 32 is 32,768 points"):
        bpy.ops.spacewarp.build_lattice(controls="prop", resolution=(32, 32, 32))
    assert not bpy.data.lattices


def test_a_bake_that_changes_nothing_says_why(empty_scene):
    import bpy

    from scenes import keyed_empty

    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.session import bake

    keyed_empty(bpy, "prop", [(1, (0, 0, 0), (0, 0, 0)), (20, (2, 1, 1), (0.5, 0.2, 1.0))])
    bpy.context.scene.frame_end = 20
    assert bpy.ops.spacewarp.build_lattice(controls="prop") == {"FINISHED"}
    lattice = bpy.data.objects["Spacewarp"]
    bend_lattice(lattice, np.random.default_rng(11), amount=0.3)
    _rest(lattice)  # written back at rest, in float32
    # The object moved, turned and scaled: its points stay at rest within it.
    lattice.location.x += 0.5
    lattice.rotation_euler.z = 0.4
    lattice.scale *= 1.5
    report = bake(bpy.context, lattice, BakeSettings())
    assert report.unchanged.startswith("the lattice's points are at rest in the lattice object")
    assert "nothing changed: the lattice's points are at rest" in report.summary()
    assert "nothing changed" in lattice.spacewarp.report
    bend_lattice(lattice, np.random.default_rng(11), amount=1e-5)  # far under 1 mm
    report = bake(bpy.context, lattice, BakeSettings())
    assert report.unchanged.startswith("the warp moves the controls less than the tolerances")
    assert "(1 mm, 0.1 deg)" in report.unchanged
    bend_lattice(lattice, np.random.default_rng(11), amount=0.3)
    assert bake(bpy.context, lattice, BakeSettings()).unchanged == ""


def test_revert_leaves_a_bone_the_bake_does_not_touch_as_the_user_posed_it(rigify_walk):
    import bpy

    from spacewarp_addon.scene.blender.actions import animated_bones

    rig = rigify_walk
    lattice = build_spacewarp(bpy, WALK_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(12), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    captured = {ref.bone_name for ref in source_samples(lattice).controls}
    assert "neck" not in captured | animated_bones(rig)
    neck = rig.pose.bones["neck"]
    neck.rotation_quaternion = (0.9, 0.3, 0.1, 0.0)  # posed after the bake
    posed = np.array(neck.rotation_quaternion)
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    np.testing.assert_array_equal(np.array(neck.rotation_quaternion), posed)


def test_flat_and_tiny_controls_are_told_apart_from_scaled_ones():
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import (
        ObjectSamples,
        SampleSet,
        unwarpable_controls,
    )

    scales = {
        "fbx": (0.01, 0.01, 0.01),  # an FBX armature's usual object scale: fine
        "stretched": (1e3, 1.0, 0.5),
        "flat": (1.0, 1.0, 1e-7),
        "small": (1e-8, 1e-8, 1e-8),  # warped as at scale 1
        "tiny": (1e-10, 1e-10, 1e-10),
    }
    frames = np.arange(1.0, 4.0)
    samples = SampleSet(frames, [ControlRef(name) for name in scales])
    for name, scale in scales.items():
        world = np.tile(np.diag([*scale, 1.0]), (3, 1, 1))
        if name == "flat":
            world[1] = np.nan  # not finite at frame 2 as well
            world[2, :3, 2] = world[2, :3, 0] + world[2, :3, 1]  # sheared into a plane
        samples.objects[name] = ObjectSamples(name, world, world, {})
    collapsed, tiny = unwarpable_controls(samples)
    assert collapsed == [("flat", [1, 2, 3])]
    assert tiny == [("tiny", [1, 2, 3])]


def test_revert_gives_an_object_the_bake_gave_an_action_its_pose_back(empty_scene):
    import bpy

    from scenes import keyed_empty

    bpy.context.scene.frame_end = 30
    parent = keyed_empty(bpy, "carrier", [(1, (0, 0, 0), (0, 0, 0)), (30, (3, 1, 0), (0, 0, 1))])
    child = bpy.data.objects.new("passenger", None)  # never animated itself
    bpy.context.scene.collection.objects.link(child)
    child.parent = parent
    child.location, child.rotation_euler = (0.5, 0.2, 0.1), (0.1, 0.2, 0.3)
    pose = np.concatenate([child.location, child.rotation_euler, child.scale])
    assert bpy.ops.spacewarp.build_lattice(controls="passenger") == {"FINISHED"}
    lattice = bpy.data.objects["Spacewarp"]
    bend_lattice(lattice, np.random.default_rng(13), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    assert child.animation_data.action is not None
    bpy.context.scene.frame_set(17)  # the baked pose, wherever it was left
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert child.animation_data.action is None
    after = np.concatenate([child.location, child.rotation_euler, child.scale])
    np.testing.assert_allclose(after, pose, atol=1e-6)


def _walk_baked_at_scale(bpy, scale: float):
    """The CMU walk (frames 1..40) at object ``scale`` under the demo preset, baked:
    {(data path, index): (K, 2) keys} and the report."""
    from spacewarp_addon.kernel.preset import Preset
    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.blender.actions import channelbag, key_values
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.lattice.presets import apply_preset
    from spacewarp_addon.scene.session import LatticeOptions, bake, build_lattice

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(WALK), update_scene_duration=True)
    rig = bpy.context.active_object
    rig.scale = (scale,) * 3
    preset = Preset.from_json(PRESET.read_text())
    options = LatticeOptions(resolution=preset.resolution, padding=preset.padding)
    lattice = build_lattice(bpy.context, [ControlRef(rig.name, "Hips")], 1, 40, options)
    apply_preset(lattice, preset)
    report = bake(bpy.context, lattice, BakeSettings())
    bag = channelbag(rig, create=False)
    return {(fc.data_path, fc.array_index): key_values(fc) for fc in bag.fcurves}, report


def test_an_armature_at_object_scale_1e_8_is_warped_as_at_scale_1(empty_scene):
    import bpy

    keys, report = _walk_baked_at_scale(bpy, 1.0)
    small, small_report = _walk_baked_at_scale(bpy, 1e-8)
    # Bone-local channels do not see the object's scale: the same keys, each
    # bake within its tolerances of the same warp (1 mm per location channel;
    # the knees follow the hips' lowering, which may differ within it, by IK).
    assert small.keys() == keys.keys()
    worst = {"location": 0.0, "rotation_euler": 0.0}
    for (path, index), values in keys.items():
        assert small[(path, index)].shape == values.shape, (path, index)
        channel = path.rpartition(".")[2]
        difference = float(np.abs(small[(path, index)] - values).max())
        worst[channel] = max(worst[channel], difference)
    assert worst["location"] < 2e-3 and worst["rotation_euler"] < np.radians(0.5), worst
    assert small_report.plants.lowered == report.plants.lowered
    assert report.plants.lowered  # the demo preset lowers the hips of this walk
