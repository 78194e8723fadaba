"""Frames stepped only where needed: a capture steps frames (one ``set_frame``
per frame, for all that needs it at once) only for controls and extra bones
whose chains hold something the F-curves cannot decide, and what it reads
while stepping is Blender's own pose, bit for bit."""

import numpy as np
import pytest
from scenes import chain_armature

pytestmark = pytest.mark.blender

FRAMES = range(1, 31)


def _refs(ob, names):
    from spacewarp_addon.scene.blender.controls import ControlRef

    return [ControlRef(ob.name, name) for name in names]


def _constrained_leaf(bpy, rng):
    """A 3-bone keyed chain whose leaf follows a keyed empty (Copy Location)."""
    ob = chain_armature(bpy, "rig", rng)
    target = bpy.data.objects.new("target", None)
    bpy.context.scene.collection.objects.link(target)
    for frame, z in ((1, 0.0), (30, 1.0)):
        target.location = (0.2, 0.1, z)
        target.keyframe_insert("location", frame=frame)
    con = ob.pose.bones["bone2"].constraints.new("COPY_LOCATION")
    con.target = target
    return ob


def test_controls_their_curves_decide_step_no_frame(empty_scene, counted):
    import bpy

    from spacewarp_addon.scene.capture.samples import FROM_CURVES, capture_with_paths

    ob = chain_armature(bpy, "rig", np.random.default_rng(3))
    _, paths = capture_with_paths(bpy.context, _refs(ob, ["bone2"]), FRAMES)
    assert paths == {"rig:bone2": FROM_CURVES}
    assert counted == []


def test_a_constraint_steps_each_frame_once_for_its_control_alone(empty_scene, counted):
    import bpy

    from spacewarp_addon.scene.capture.samples import FROM_CURVES, capture_with_paths

    ob = _constrained_leaf(bpy, np.random.default_rng(4))
    refs = _refs(ob, ["bone1", "bone2"])
    samples, paths = capture_with_paths(bpy.context, refs, FRAMES)
    assert paths == {"rig:bone1": FROM_CURVES, "rig:bone2": "frames (constraint on bone2)"}
    assert counted == list(FRAMES)
    # Stepped or not, the stepped control is the same as when everything steps.
    counted.clear()
    every, every_paths = capture_with_paths(bpy.context, refs, FRAMES, step_all=True)
    assert set(every_paths.values()) == {"frames (asked to)"}
    assert counted == list(FRAMES)
    arm, all_stepped = samples.armatures["rig"], every.armatures["rig"]
    leaf = arm.bones.index("bone2")
    assert np.array_equal(arm.pose[:, leaf], all_stepped.pose[:, leaf])
    for name, values in arm.channels.items():
        assert np.array_equal(values[:, leaf], all_stepped.channels[name][:, leaf]), name


def test_extra_bones_alone_step_frames_and_say_so(empty_scene, counted):
    import bpy

    from spacewarp_addon.scene.capture.samples import FROM_CURVES, capture_with_paths

    ob = _constrained_leaf(bpy, np.random.default_rng(5))
    samples, paths = capture_with_paths(
        bpy.context, _refs(ob, ["bone1"]), FRAMES, extra_bones={"rig": ["bone2"]}
    )
    assert paths == {
        "rig:bone1": FROM_CURVES,
        "extra bones": "frames (constraint on bone2)",
    }
    assert counted == list(FRAMES)
    assert set(samples.armatures["rig"].extra) == {"bone2"}


def test_stepped_reads_are_blenders_pose_matrices(empty_scene):
    """The stepped reader's float32 rows, turned into matrices after the frame
    loop, are each bone's ``matrix`` at each frame, bit for bit."""
    import bpy

    from spacewarp_addon.scene.capture.samples import capture

    ob = _constrained_leaf(bpy, np.random.default_rng(6))
    samples = capture(
        bpy.context, _refs(ob, ["bone2"]), FRAMES, extra_bones={"rig": ["bone1"]}, step_all=True
    )
    arm = samples.armatures["rig"]
    scene = bpy.context.scene
    for f, frame in enumerate(FRAMES):
        scene.frame_set(frame)
        for b, name in enumerate(arm.bones):
            pb = ob.pose.bones[name]
            expected = np.array(pb.matrix, np.float32).astype(float)
            assert np.array_equal(arm.pose[f, b], expected), (frame, name)
            assert np.array_equal(
                arm.channels["location"][f, b], np.array(pb.location, np.float32)
            ), (frame, name)
        assert np.array_equal(
            arm.extra["bone1"][f], np.array(ob.pose.bones["bone1"].matrix, np.float32)
        )
        assert np.array_equal(arm.world[f], np.array(ob.matrix_world))


def _switch_rig(bpy):
    """Bones "a" and "b" keyed; "c" follows them through an Armature
    constraint, "b" at weight 0; "b" follows a keyed empty (Copy Location)."""
    data = bpy.data.armatures.new("rig")
    ob = bpy.data.objects.new("rig", data)
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    for i, name in enumerate("abc"):
        eb = data.edit_bones.new(name)
        eb.head, eb.tail = (i * 0.5, 0.0, 0.0), (i * 0.5, 0.4, 0.1)
    bpy.ops.object.mode_set(mode="OBJECT")
    for frame, x in ((1, 0.0), (30, 1.0)):
        for name in "ab":
            ob.pose.bones[name].location = (x, x * (name == "b"), 0.5 * x)
            ob.pose.bones[name].keyframe_insert("location", frame=frame)
    empty = bpy.data.objects.new("empty", None)
    bpy.context.scene.collection.objects.link(empty)
    for frame, z in ((1, 0.0), (30, 2.0)):
        empty.location = (0.3, 0.0, z)
        empty.keyframe_insert("location", frame=frame)
    ob.pose.bones["b"].constraints.new("COPY_LOCATION").target = empty
    switch = ob.pose.bones["c"].constraints.new("ARMATURE")
    for name, weight in (("a", 1.0), ("b", 0.0)):
        target = switch.targets.new()
        target.target, target.subtarget, target.weight = ob, name, weight
    return ob


def _pose_at(bpy, ob, bone, frames):
    scene = bpy.context.scene
    out = []
    for frame in frames:
        scene.frame_set(frame)
        out.append(np.array(ob.pose.bones[bone].matrix))
    return np.array(out)


def test_an_armature_target_of_steady_weight_0_is_no_dependency(empty_scene):
    """Blender skips such a target: switching off what it needs changes nothing."""
    import bpy

    from spacewarp_addon.scene.capture.samples import dependency_bones, skipping_unneeded_bones

    ob = _switch_rig(bpy)
    assert dependency_bones(ob, ["c"]) == {"a", "c"}
    full = _pose_at(bpy, ob, "c", FRAMES)
    with skipping_unneeded_bones(ob, ["c"]):
        assert not ob.pose.bones["b"].constraints[0].enabled
        skipped = _pose_at(bpy, ob, "c", FRAMES)
    assert ob.pose.bones["b"].constraints[0].enabled
    assert np.array_equal(skipped, full)
    # A weight keyed somewhere may be more than 0 at another frame: a dependency.
    ob.pose.bones["c"].constraints[0].targets[1].keyframe_insert("weight", frame=1)
    assert dependency_bones(ob, ["c"]) == {"a", "b", "c"}


def test_drivers_of_unneeded_bones_armature_data_are_muted_within(empty_scene):
    import bpy

    from spacewarp_addon.scene.capture.samples import skipping_unneeded_bones

    ob = _switch_rig(bpy)
    ob.data["ease"] = 0.5
    drivers = {}
    for name in "ab":
        fcurve = ob.data.bones[name].driver_add("bbone_easein")
        variable = fcurve.driver.variables.new()
        variable.targets[0].id_type = "ARMATURE"
        variable.targets[0].id = ob.data
        variable.targets[0].data_path = '["ease"]'
        fcurve.driver.expression = variable.name
        drivers[name] = fcurve
    with skipping_unneeded_bones(ob, ["c"]):
        assert drivers["b"].mute and not drivers["a"].mute
    assert not drivers["b"].mute
    # Armature data another object shows too: its drivers may serve that one.
    other = bpy.data.objects.new("other", ob.data)
    bpy.context.scene.collection.objects.link(other)
    with skipping_unneeded_bones(ob, ["c"]):
        assert not drivers["b"].mute
