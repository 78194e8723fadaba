"""Nothing lost in the add-on: a failed second bake keeps the first, Revert
refuses without its source, actions Blender would not play as written are
refused, an undeformed lattice writes nothing, and Bake finds its lattice."""

import json

import numpy as np
import pytest
from conftest import ROOT
from scenes import (
    RIGIFY_CONTROLS,
    assert_same_snapshot,
    bend_lattice,
    fail_write_at,
    fcurve_snapshot,
    keyed_empty,
)

from spacewarp_addon.scene.bake._keyfit import ChannelFit

pytestmark = pytest.mark.blender


def _build(bpy, controls, **options):
    assert bpy.ops.spacewarp.build_lattice(controls=";".join(controls), **options) == {"FINISHED"}
    return [ob for ob in bpy.data.objects if ob.type == "LATTICE" and ob.spacewarp.is_warp][-1]


def test_a_failed_second_bake_keeps_the_first(rigify_cycle, monkeypatch, addon):
    import bpy

    rig = rigify_cycle
    lattice = _build(bpy, [f"rig:{n}" for n in RIGIFY_CONTROLS])
    bend_lattice(lattice, np.random.default_rng(60), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    first = fcurve_snapshot(rig)
    actions = sorted(a.name for a in bpy.data.actions)
    bend_lattice(lattice, np.random.default_rng(61), amount=0.3)
    fail_write_at(monkeypatch, addon, 2)
    with pytest.raises(RuntimeError, match="injected failure"):
        bpy.ops.spacewarp.bake(lattice=lattice.name)
    assert_same_snapshot(fcurve_snapshot(rig), first)
    assert sorted(a.name for a in bpy.data.actions) == actions
    assert len(lattice.spacewarp.sources) == 1


def test_revert_without_its_source_copy_changes_nothing(rigify_cycle):
    import bpy

    rig = rigify_cycle
    lattice = _build(bpy, [f"rig:{n}" for n in RIGIFY_CONTROLS])
    bend_lattice(lattice, np.random.default_rng(62), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    baked = fcurve_snapshot(rig)
    bpy.data.actions.remove(lattice.spacewarp.sources[0].source)
    with pytest.raises(RuntimeError, match="source copy of rig is missing"):
        bpy.ops.spacewarp.revert(lattice=lattice.name)
    after = fcurve_snapshot(rig)
    for key, keys in baked.items():
        np.testing.assert_array_equal(after[key], keys)


def _two_props(bpy):
    keys = [(f, (0.1 * f, np.sin(f / 4), 0.0), (0.0, 0.0, 0.05 * f)) for f in range(1, 41, 5)]
    first = keyed_empty(bpy, "First", keys)
    second = bpy.data.objects.new("Second", None)
    bpy.context.scene.collection.objects.link(second)
    return first, second


def test_an_action_another_object_plays_is_refused(empty_scene):
    import bpy

    first, second = _two_props(bpy)
    second.animation_data_create()
    second.animation_data.action = first.animation_data.action
    second.animation_data.action_slot = first.animation_data.action_slot
    lattice = _build(bpy, ["First"])
    bend_lattice(lattice, np.random.default_rng(63), amount=0.3)
    before = fcurve_snapshot(first)
    with pytest.raises(RuntimeError, match="also played by Second"):
        bpy.ops.spacewarp.bake(lattice=lattice.name)
    after = fcurve_snapshot(first)
    for key, keys in before.items():
        np.testing.assert_array_equal(after[key], keys)
    assert len(lattice.spacewarp.sources) == 0


@pytest.mark.parametrize(("blend", "influence"), [("ADD", 1.0), ("REPLACE", 0.5), ("COMBINE", 1.0)])
def test_an_action_blended_over_the_nla_is_refused(empty_scene, blend, influence):
    import bpy

    first, _ = _two_props(bpy)
    track = first.animation_data.nla_tracks.new()
    base = bpy.data.actions.new("Base")
    track.strips.new("Base", 1, base)
    lattice = _build(bpy, ["First"])
    bend_lattice(lattice, np.random.default_rng(64), amount=0.3)
    first.animation_data.action_blend_type = blend
    first.animation_data.action_influence = influence
    with pytest.raises(RuntimeError, match="blended over its NLA strips"):
        bpy.ops.spacewarp.bake(lattice=lattice.name)


def test_an_undeformed_lattice_writes_nothing_on_every_bone_of_a_clip(empty_scene):
    import bpy

    bpy.ops.import_anim.bvh(filepath=str(ROOT / "tests" / "data" / "cmu_12_03_walk.bvh"))
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 566
    before = fcurve_snapshot(rig)
    lattice = _build(bpy, [f"{rig.name}:{pb.name}" for pb in rig.pose.bones])
    for mode in ("KEEP_KEYS", "ALL_FRAMES"):
        assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode=mode) == {"FINISHED"}
        after = fcurve_snapshot(rig)
        assert after.keys() == before.keys()
        for key, keys in before.items():
            np.testing.assert_array_equal(after[key], keys)
    assert "Baked 0 of" in lattice.spacewarp.report


def test_bake_right_after_build_in_pose_mode_finds_the_lattice(rigify_walk):
    import bpy

    rig = rigify_walk
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="POSE")
    from spacewarp_addon.scene.blender import compat

    for pb in rig.pose.bones:
        compat.set_bone_selected(pb, pb.name in ("torso", "foot_ik.L"))
    assert bpy.ops.spacewarp.build_lattice() == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    bend_lattice(lattice, np.random.default_rng(65), amount=0.3)
    assert bpy.context.active_object == rig
    assert bpy.ops.spacewarp.bake() == {"FINISHED"}
    assert "rig:torso" in lattice.spacewarp.report
    assert len(lattice.spacewarp.sources) == 1


def test_only_channels_that_needed_more_keys_fell_back():
    assert not ChannelFit("location", 0, 4, 4, 0.0, "refine").fell_back
    assert ChannelFit("location", 0, 4, 6, 0.0, "refine").fell_back
    assert ChannelFit("location", 0, 4, 4, 0.0, "channel").fell_back
    assert not ChannelFit("location", 0, 4, 4, 0.0, "handles").fell_back


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"[" * 50000 + b"]" * 50000, "nested too deeply"),
        ('{"format": "d\u00e9j\u00e0"}'.encode("latin-1"), "not UTF-8"),
        (json.dumps({"format": "spacewarp-preset", "version": 1}).encode(), "missing"),
    ],
)
def test_a_broken_preset_is_reported_without_a_traceback(empty_scene, tmp_path, content, message):
    import bpy

    _two_props(bpy)
    lattice = _build(bpy, ["First"])
    before = np.array([p.co_deform[:] for p in lattice.data.points])
    (tmp_path / "p.json").write_bytes(content)
    with pytest.raises(RuntimeError) as error:
        bpy.ops.spacewarp.load_preset(filepath=str(tmp_path / "p.json"), lattice=lattice.name)
    assert message in str(error.value) and "Traceback" not in str(error.value)
    np.testing.assert_array_equal([p.co_deform[:] for p in lattice.data.points], before)
    with pytest.raises(RuntimeError, match="Could not write the preset") as error:
        bpy.ops.spacewarp.save_preset(filepath=str(tmp_path), lattice=lattice.name)
    assert "Traceback" not in str(error.value)


def test_a_control_animated_only_through_nla_is_warped(empty_scene):
    import bpy

    from scenes import assert_bake_matches_warp

    first, _ = _two_props(bpy)
    adt = first.animation_data
    action = adt.action
    track = adt.nla_tracks.new()
    track.strips.new("Walk", 1, action)
    adt.action = None
    lattice = _build(bpy, ["First"])
    bend_lattice(lattice, np.random.default_rng(66), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert_bake_matches_warp(bpy, lattice)
    assert adt.action is not None and adt.action != action  # the strip's action is untouched
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert adt.action is None and track.strips[0].action == action
