"""Layers stacked, re-baked and exported, as a new user meets them: each layer's
change is its own warp's of the source, names stay as they were, a layer
changes the baked range only, and the FBX export holds what plays."""

import math

import numpy as np
import pytest
from conftest import PRESET, WALK, batch, walk_baked_to_fbx
from scenes import played_heads, played_matrices

pytestmark = pytest.mark.blender


def _two_lattice_scene(bpy):
    """An empty keyed over frames 1 to 60 and two Spacewarp lattices around it,
    each bent its own way (both built over the source): (empty, L1, L2)."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 60
    ctl = bpy.data.objects.new("Ctl", None)
    scene.collection.objects.link(ctl)
    keys = {1: (0, 0, 0), 20: (2, 1, 40), 40: (4, -1, 90), 60: (6, 0, 170)}
    for frame, (x, y, angle) in keys.items():
        ctl.location = (x, y, 0)
        ctl.rotation_euler = (0, 0, math.radians(angle))
        ctl.keyframe_insert("location", frame=frame)
        ctl.keyframe_insert("rotation_euler", frame=frame)

    def lattice(bend):
        assert bpy.ops.spacewarp.build_lattice(controls="Ctl") == {"FINISHED"}
        ob = [o for o in bpy.data.objects if o.type == "LATTICE"][-1]
        for point in ob.data.points:
            point.co_deform = bend(*point.co)
        return ob

    first = lattice(lambda x, y, z: (x + 0.2 * (1 - 4 * y * y), y, z + 0.1 * (1 - 4 * x * x)))
    second = lattice(lambda x, y, z: (x, y + 0.2 * (0.25 - x * x), z + 0.4 * (0.25 - y * y)))
    return ctl, first, second


def _layer_strip(ob, lattice):
    from spacewarp_addon.scene.bake.layer import find_layer

    return find_layer(ob, lattice).strips[0]


def test_a_second_layer_is_its_own_warp_whatever_the_first_ones_influence(empty_scene):
    import bpy

    ctl, first, second = _two_lattice_scene(bpy)
    frames = range(1, 61)
    source = played_matrices(bpy, ctl, frames)
    assert bpy.ops.spacewarp.bake(lattice=second.name) == {"FINISHED"}
    alone = played_matrices(bpy, ctl, frames)  # the Action bake of the second lattice alone
    assert bpy.ops.spacewarp.revert(lattice=second.name) == {"FINISHED"}
    assert bpy.ops.spacewarp.bake(lattice=first.name, target="LAYER") == {"FINISHED"}
    first_only = played_matrices(bpy, ctl, frames)

    _layer_strip(ctl, first).influence = 1.0  # baked over a first layer at full influence
    assert bpy.ops.spacewarp.bake(lattice=second.name, target="LAYER") == {"FINISHED"}
    report = second.spacewarp.report
    assert "this layer alone over the source" in report, report
    _layer_strip(ctl, first).influence = 0.0
    got = played_matrices(bpy, ctl, frames)
    np.testing.assert_allclose(got[:, :3, 3], alone[:, :3, 3], atol=1e-4)
    np.testing.assert_allclose(got[:, :3, :3], alone[:, :3, :3], atol=1e-4)

    # Locations add: the first at one half plus the second.
    _layer_strip(ctl, first).influence = 0.5
    both = played_matrices(bpy, ctl, frames)
    half = source + (first_only - source) / 2
    expected = half[:, :3, 3] + alone[:, :3, 3] - source[:, :3, 3]
    np.testing.assert_allclose(both[:, :3, 3], expected, atol=1e-4)


def test_a_lattice_built_over_a_layer_captures_the_source(empty_scene):
    import bpy

    from spacewarp_addon.scene.capture.samples import SAMPLES_KEY, SampleSet

    ctl, first, _ = _two_lattice_scene(bpy)
    before = SampleSet.from_idprop(first[SAMPLES_KEY]).world_matrices()
    assert bpy.ops.spacewarp.bake(lattice=first.name, target="LAYER") == {"FINISHED"}
    assert bpy.ops.spacewarp.build_lattice(controls="Ctl") == {"FINISHED"}
    third = [o for o in bpy.data.objects if o.type == "LATTICE"][-1]
    captured = SampleSet.from_idprop(third[SAMPLES_KEY]).world_matrices()
    np.testing.assert_allclose(captured, before, atol=1e-6)
    assert not any(t.mute for t in ctl.animation_data.nla_tracks)  # unmuted again


def _names(ob) -> list:
    """(track, strip, action) names of every NLA track of ``ob``, bottom first."""
    return [
        (t.name, t.strips[0].name, t.strips[0].action.name)
        for t in ob.animation_data.nla_tracks
        if len(t.strips)
    ]


def test_a_re_bake_keeps_the_names_and_the_animators_track_name(empty_scene):
    import bpy

    from spacewarp_addon.scene.bake.layer import find_layer

    ctl, first, second = _two_lattice_scene(bpy)
    assert bpy.ops.spacewarp.bake(lattice=first.name, target="LAYER") == {"FINISHED"}
    names = _names(ctl)
    actions = {a.name for a in bpy.data.actions}
    first.data.points[0].co_deform.x += 0.05
    assert bpy.ops.spacewarp.bake(lattice=first.name, target="LAYER") == {"FINISHED"}
    assert _names(ctl) == names
    assert {a.name for a in bpy.data.actions} == actions

    find_layer(ctl, first).name = "My warp"
    assert bpy.ops.spacewarp.bake(lattice=first.name, target="LAYER") == {"FINISHED"}
    assert bpy.ops.spacewarp.bake(lattice=second.name, target="LAYER") == {"FINISHED"}
    assert find_layer(ctl, first).name == "My warp"
    assert find_layer(ctl, second).name == f"Spacewarp {second.name}"
    assert bpy.ops.spacewarp.revert(lattice=second.name) == {"FINISHED"}
    assert find_layer(ctl, first).name == "My warp"
    assert {a.name for a in bpy.data.actions} == actions


def test_outside_the_baked_frames_a_layer_plays_the_source_as_an_action_bake(empty_scene):
    import bpy

    scene = empty_scene
    ctl = bpy.data.objects.new("Clip", None)
    scene.collection.objects.link(ctl)
    ctl.rotation_mode = "QUATERNION"  # as an imported clip's bones: the change is fitted
    for frame in range(1, 61):  # keyed every frame, as a mocap clip
        t = frame / 60
        ctl.location = (4 * t, math.sin(6 * t), 0.3 * t * t)
        half = 1.5 * t
        ctl.rotation_quaternion = (math.cos(half), 0.1 * t, 0.0, math.sin(half))
        ctl.keyframe_insert("location", frame=frame)
        ctl.keyframe_insert("rotation_quaternion", frame=frame)
    scene.frame_start, scene.frame_end = 1, 30  # the range trimmed
    assert bpy.ops.spacewarp.build_lattice(controls="Clip") == {"FINISHED"}
    lattice = bpy.context.active_object
    for point in lattice.data.points:
        x, y, z = point.co
        point.co_deform = (x + 0.2 * (1 - 4 * y * y), y + 0.1 * x, z + 0.1 * (1 - 4 * x * x))
    frames = range(1, 61)
    source = played_matrices(bpy, ctl, frames)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    action = played_matrices(bpy, ctl, frames)
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, target="LAYER") == {"FINISHED"}
    layered = played_matrices(bpy, ctl, frames)
    assert np.abs(layered[:30] - source[:30]).max() > 0.05  # warped inside
    np.testing.assert_allclose(layered[30:], source[30:], atol=1e-6)
    np.testing.assert_allclose(layered, action, atol=1e-4)


def test_the_fbx_export_of_a_layer_bake_holds_what_plays(tmp_path, addon):
    """One take, the source and its layer as played: not the source, nor the
    change read as a pose."""
    import bpy

    rig, exported = walk_baked_to_fbx(tmp_path, "--target", "layer")
    frames = [2, 13, 24]
    names = [pb.name for pb in rig.pose.bones]
    expected = played_heads(bpy, rig, frames, names)
    rig.animation_data.nla_tracks["Spacewarp"].mute = True
    assert np.abs(played_heads(bpy, rig, frames, names) - expected).max() > 0.01  # a real warp
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.import_scene.fbx(filepath=str(exported)) == {"FINISHED"}
    takes = [a.name for a in bpy.data.actions]
    assert len(takes) == 1, takes
    again = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
    np.testing.assert_allclose(played_heads(bpy, again, frames, names), expected, atol=2e-3)


def test_the_batch_on_its_own_layer_output_refuses_a_second_warp_or_replaces_its_own(
    tmp_path, addon
):
    import bpy

    first, again, rebaked = (tmp_path / f"{n}.blend" for n in ("first", "again", "rebaked"))
    short = ("--frames", "2:24", "--target", "layer")
    result = batch(WALK, "--preset", PRESET, *short, "-o", first)
    assert result.returncode == 0, result.stderr[-3000:]
    result = batch(first, "--preset", PRESET, *short, "-o", again)
    assert result.returncode == 2 and not again.exists(), result.stderr[-3000:]
    line = result.stderr.strip().splitlines()[-1]
    assert "already plays Spacewarp layers" in line and "--lattice 'Spacewarp'" in line, line
    result = batch(first, "--lattice", "Spacewarp", *short, "-o", rebaked)
    assert result.returncode == 0, result.stderr[-3000:]
    heads = {}
    for path in (first, rebaked):
        bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False)
        rig = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
        names = [pb.name for pb in rig.pose.bones]
        tracks = [t.name for t in rig.animation_data.nla_tracks]
        # One layer, over the source (a base only where the source leaves a channel unkeyed).
        assert tracks[-2:] == ["Spacewarp Source", "Spacewarp"], tracks
        assert tracks[:-2] in ([], ["Spacewarp Base"]), tracks
        heads[path] = played_heads(bpy, rig, [2, 13, 24], names)
    np.testing.assert_allclose(heads[rebaked], heads[first], atol=1e-5)
