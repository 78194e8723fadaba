"""The warp as a layer (target='LAYER'): checked against Blender's own NLA
evaluation, world matrices read back after ``frame_set``."""

from pathlib import Path

import numpy as np
import pytest
from conftest import PanelRecorder
from scenes import RIGIFY_CONTROLS, bend_lattice, build_spacewarp, keyed_empty, played_matrices

from spacewarp_addon.scene.blender.actions import read_keys
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

pytestmark = pytest.mark.blender


def _world(bpy, rig, bones, frames) -> np.ndarray:
    """(F, C, 4, 4) world matrices of ``bones`` of ``rig`` as Blender plays them."""
    scene = bpy.context.scene
    out = np.empty((len(frames), len(bones), 4, 4))
    for f, frame in enumerate(frames):
        scene.frame_set(frame)
        for c, name in enumerate(bones):
            out[f, c] = np.array(rig.matrix_world @ rig.pose.bones[name].matrix)
    return out


def _pose(rig) -> dict:
    """Every pose bone's channels as the file holds them now."""
    return {
        pb.name: (
            tuple(pb.location),
            tuple(pb.rotation_quaternion),
            tuple(pb.rotation_euler),
            tuple(pb.scale),
        )
        for pb in rig.pose.bones
    }


def _keys(action) -> dict:
    """{(slot, data_path, index): every key attribute} of an action, bit for bit."""
    from bpy_extras.anim_utils import action_get_channelbag_for_slot

    out = {}
    for slot in action.slots:
        bag = action_get_channelbag_for_slot(action, slot)
        for fc in bag.fcurves if bag else ():
            keys = read_keys(fc)
            out[(slot.identifier, fc.data_path, fc.array_index)] = {
                k: v.tobytes() for k, v in keys.items()
            } | {"modifiers": tuple(m.type for m in fc.modifiers)}
    return out


def _assert_close(a, b, position, degrees, what):
    """World matrices (..., 4, 4) equal within ``position`` and ``degrees``."""
    distance = np.linalg.norm(a[..., :3, 3] - b[..., :3, 3], axis=-1)
    ra = a[..., :3, :3] / np.linalg.norm(a[..., :3, :3], axis=-2)[..., None, :]
    rb = b[..., :3, :3] / np.linalg.norm(b[..., :3, :3], axis=-2)[..., None, :]
    cos = (np.trace(np.swapaxes(ra, -1, -2) @ rb, axis1=-2, axis2=-1) - 1) / 2
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert distance.max() <= position, f"{what}: {distance.max()} > {position}"
    assert angle.max() <= degrees, f"{what}: {angle.max()} deg > {degrees}"


def _layer_strip(rig, name="Spacewarp"):
    return rig.animation_data.nla_tracks[name].strips[0]


def test_layer_bake_plays_the_action_bake_at_one_and_the_source_at_zero(rigify_walk):
    import bpy

    rig = rigify_walk
    bones = RIGIFY_CONTROLS
    frames = range(1, 49)
    adt = rig.animation_data
    source_action, source_slot = adt.action, adt.action_slot
    source_keys = _keys(source_action)
    lattice = build_spacewarp(bpy, bones)
    bend_lattice(lattice, np.random.default_rng(24), amount=0.3)
    diagonal = kernel_lattice(lattice).diagonal
    source = _world(bpy, rig, bones, frames)
    bpy.context.scene.frame_set(1)
    pose_before = _pose(rig)
    actions_before = set(bpy.data.actions)

    assert bpy.ops.spacewarp.bake(lattice=lattice.name, target="LAYER") == {"FINISHED"}
    assert adt.action is None
    assert [t.name for t in adt.nla_tracks] == ["Spacewarp Base", "Spacewarp Source", "Spacewarp"]
    strip = _layer_strip(rig)
    assert strip.blend_type == "COMBINE"
    assert _keys(source_action) == source_keys  # not a key changed, not a channel added
    layered = _world(bpy, rig, bones, frames)
    strip.influence = 0.0
    _assert_close(_world(bpy, rig, bones, frames), source, 1e-6, 1e-4, "influence 0")
    strip.influence = 0.5
    half = _world(bpy, rig, bones, frames)
    assert np.abs(half - source).max() > 1e-3 and np.abs(half - layered).max() > 1e-3
    # IK feet blend their planted positions: during a contact a half-faded
    # foot moves no more than the source and the warped foot do on average.
    from spacewarp_addon.scene.feet.plants import stored_contacts

    contacts = stored_contacts(lattice.spacewarp)
    assert contacts
    for contact in contacts:
        c = bones.index(contact.foot.rpartition(":")[2])
        rows = slice(int(contact.start) - 1, int(contact.end))

        def travel(world, rows=rows, c=c):
            return np.linalg.norm(np.diff(world[rows, c, :3, 3], axis=0), axis=1).sum()

        assert travel(half) <= (travel(source) + travel(layered)) / 2 + 1e-6
    strip.influence = 1.0
    adt.nla_tracks["Spacewarp"].mute = True
    _assert_close(_world(bpy, rig, bones, frames), source, 1e-6, 1e-4, "muted")
    adt.nla_tracks["Spacewarp"].mute = False

    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert len(adt.nla_tracks) == 0
    assert adt.action == source_action and adt.action_slot == source_slot
    assert set(bpy.data.actions) == actions_before
    bpy.context.scene.frame_set(1)
    assert _pose(rig) == pose_before
    assert _keys(source_action) == source_keys

    # The same warp baked into the action: the same world matrices.
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    _assert_close(layered, _world(bpy, rig, bones, frames), 1e-5 * diagonal, 0.01, "influence 1")


KICK = Path(__file__).resolve().parent / "data" / "cmu_10_01_soccer_kick.bvh"


def test_a_mocap_layer_with_planted_feet_plays_the_action_bake(empty_scene):
    import bpy

    from spacewarp_addon.scene.feet.plants import plant_setup_of

    bpy.ops.import_anim.bvh(filepath=str(KICK), update_scene_fps=True)
    rig = bpy.context.active_object
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 60
    frames = range(1, 61)
    source_action = rig.animation_data.action
    source_keys = _keys(source_action)
    assert bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:Hips") == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    legs = plant_setup_of(lattice).legs
    assert legs  # the FK legs are solved again to keep the feet planted
    bones = ["Hips"] + [b for leg in legs for b in (leg.thigh, leg.shin, leg.foot)]
    bend_lattice(lattice, np.random.default_rng(7), amount=0.25)
    diagonal = kernel_lattice(lattice).diagonal
    source = _world(bpy, rig, bones, frames)

    assert bpy.ops.spacewarp.bake(lattice=lattice.name, target="LAYER") == {"FINISHED"}
    assert _keys(source_action) == source_keys
    layered = _world(bpy, rig, bones, frames)
    assert np.abs(layered - source)[..., :3, 3].max() > 0.01 * diagonal
    # The panel shows the layer's influence and mute, and that FK feet may slide between.
    bpy.context.view_layer.objects.active = lattice
    panel = PanelRecorder()
    bpy.types.VIEW3D_PT_spacewarp.draw(panel, bpy.context)
    for call in (("prop", "influence"), ("prop", "mute"), ("operator", "spacewarp.apply_layer")):
        assert call in panel.calls
    assert any(c[0] == "label" and "may slide" in c[1] for c in panel.calls)
    assert "may slide" in lattice.spacewarp.report
    track = rig.animation_data.nla_tracks["Spacewarp"]
    track.mute = True
    _assert_close(_world(bpy, rig, bones, frames), source, 1e-6, 1e-4, "muted")
    track.mute = False
    track.strips[0].influence = 0.0
    _assert_close(_world(bpy, rig, bones, frames), source, 1e-6, 1e-4, "influence 0")

    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert _keys(source_action) == source_keys
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    _assert_close(layered, _world(bpy, rig, bones, frames), 1e-5 * diagonal, 0.01, "influence 1")


@pytest.mark.parametrize("mode", ["KEEP_KEYS", "ALL_FRAMES"])
def test_a_cyclic_source_keeps_cycling_under_its_layer(rigify_cycle, mode):
    import bpy

    rig = rigify_cycle
    bones = RIGIFY_CONTROLS
    lattice = build_spacewarp(bpy, bones)  # frames 1..49, one cycle of 48
    bend_lattice(lattice, np.random.default_rng(80), amount=0.3)
    diagonal = kernel_lattice(lattice).diagonal
    bpy.context.scene.frame_end = 120  # the scene plays on past the cycle's keys
    frames = range(1, 121)
    source = _world(bpy, rig, bones, frames)

    assert bpy.ops.spacewarp.bake(lattice=lattice.name, target="LAYER", mode=mode) == {"FINISHED"}
    source_strip = rig.animation_data.nla_tracks["Spacewarp Source"].strips[0]
    assert source_strip.frame_start <= 1 and source_strip.frame_end >= 120
    layered = _world(bpy, rig, bones, frames)
    # Past the range the positions repeat with the cycle: frame 49 + f plays frame 1 + f.
    _assert_close(layered[48:96], layered[0:48], 1e-5 * diagonal, 0.1, "layer cycles")
    track = rig.animation_data.nla_tracks["Spacewarp"]
    track.mute = True
    _assert_close(_world(bpy, rig, bones, frames), source, 1e-6, 1e-4, "source cycles")
    track.mute = False

    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode=mode) == {"FINISHED"}
    # Over the whole scene range, as the Action bake's curves cycle.
    _assert_close(layered, _world(bpy, rig, bones, frames), 1e-5 * diagonal, 0.01, "influence 1")


def test_several_lattices_each_get_a_track_in_bake_order(rigify_walk):
    import bpy

    rig = rigify_walk
    adt = rig.animation_data
    source_action = adt.action
    bones = RIGIFY_CONTROLS
    frames = range(1, 49)
    source = _world(bpy, rig, bones, frames)
    bpy.context.scene.frame_set(1)
    pose_before = _pose(rig)
    actions_before = set(bpy.data.actions)
    first = build_spacewarp(bpy, bones)
    bend_lattice(first, np.random.default_rng(1), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=first.name, target="LAYER") == {"FINISHED"}
    one = _world(bpy, rig, bones, frames)
    second = build_spacewarp(bpy, bones[:3])  # captures the source (the layers muted)
    bend_lattice(second, np.random.default_rng(2), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=second.name, target="LAYER") == {"FINISHED"}
    names = [t.name for t in adt.nla_tracks]
    assert names == [
        "Spacewarp Base",
        "Spacewarp Source",
        f"Spacewarp {first.name}",
        f"Spacewarp {second.name}",
    ]
    two = _world(bpy, rig, bones, frames)
    assert np.abs(two - one)[..., :3, 3].max() > 1e-3
    adt.nla_tracks[f"Spacewarp {second.name}"].mute = True
    _assert_close(_world(bpy, rig, bones, frames), one, 1e-6, 1e-3, "second muted")
    adt.nla_tracks[f"Spacewarp {second.name}"].mute = False

    # Baking the first again replaces its own track, in its place; the second stays.
    kept = _keys(adt.nla_tracks[f"Spacewarp {second.name}"].strips[0].action)
    bend_lattice(first, np.random.default_rng(3), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=first.name, target="LAYER") == {"FINISHED"}
    assert [t.name for t in adt.nla_tracks] == names
    assert _keys(adt.nla_tracks[f"Spacewarp {second.name}"].strips[0].action) == kept

    assert bpy.ops.spacewarp.revert(lattice=first.name) == {"FINISHED"}
    assert [t.name for t in adt.nla_tracks] == ["Spacewarp Base", "Spacewarp Source", "Spacewarp"]
    assert bpy.ops.spacewarp.revert(lattice=second.name) == {"FINISHED"}
    assert len(adt.nla_tracks) == 0 and adt.action == source_action
    assert set(bpy.data.actions) == actions_before
    bpy.context.scene.frame_set(1)
    assert _pose(rig) == pose_before
    _assert_close(_world(bpy, rig, bones, frames), source, 1e-6, 1e-4, "all reverted")


def test_apply_layer_merges_into_the_source_with_its_keys_and_revert_gives_it_back(rigify_walk):
    import bpy

    from spacewarp_addon.scene.blender.actions import channelbag

    rig = rigify_walk
    adt = rig.animation_data
    source_action = adt.action
    source_keys = _keys(source_action)
    key_frames = {
        (fc.data_path, fc.array_index): {round(k.co[0], 3) for k in fc.keyframe_points}
        for fc in channelbag(rig, create=False).fcurves
    }
    bones = RIGIFY_CONTROLS
    frames = range(1, 49)
    lattice = build_spacewarp(bpy, bones)
    bend_lattice(lattice, np.random.default_rng(5), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, target="LAYER") == {"FINISHED"}
    layered = _world(bpy, rig, bones, frames)

    assert bpy.ops.spacewarp.apply_layer(lattice=lattice.name) == {"FINISHED"}
    assert len(adt.nla_tracks) == 0 and adt.action == source_action
    assert not any(a.get("spacewarp_layer") or a.get("spacewarp_base") for a in bpy.data.actions)
    assert _keys(source_action) != source_keys
    for fc in channelbag(rig, create=False).fcurves:  # the animator's keys stay at their frames
        frames_now = {round(k.co[0], 3) for k in fc.keyframe_points}
        assert key_frames.get((fc.data_path, fc.array_index), set()) <= frames_now
    # Within the bake's tolerances (1 mm, 0.1 degrees) of the layer it merged.
    _assert_close(_world(bpy, rig, bones, frames), layered, 2e-3, 0.2, "applied")
    with pytest.raises(RuntimeError, match="no layer to apply"):
        bpy.ops.spacewarp.apply_layer(lattice=lattice.name)

    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert _keys(source_action) == source_keys


def test_the_batch_writes_the_layer_and_reports_its_tracks(tmp_path, addon):
    import json
    import subprocess
    import sys

    import bpy

    batch = Path(__file__).resolve().parent.parent / "scripts" / "spacewarp_batch.py"
    preset = Path(__file__).resolve().parent.parent / "demo" / "curve_walk.json"
    files = {}
    for target in ("layer", "action"):
        files[target] = tmp_path / f"{target}.blend"
        report = tmp_path / f"{target}.json"
        result = subprocess.run(
            [sys.executable, str(batch), str(KICK), "--preset", str(preset), "--frames", "1:40"]
            + ["--target", target, "-o", str(files[target]), "--report", str(report)],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 0, result.stderr[-3000:]
    document = json.loads((tmp_path / "layer.json").read_text())
    assert document["target"] == "layer" and document["settings"]["target"] == "layer"
    assert document["tracks"] == {"cmu_10_01_soccer_kick": ["Spacewarp"]}

    bpy.ops.import_anim.bvh(filepath=str(KICK), update_scene_fps=True)
    imported = _keys(bpy.context.active_object.animation_data.action)
    worlds = {}
    for target, path in files.items():
        bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False)
        rig = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
        bones = [pb.name for pb in rig.pose.bones]
        worlds[target] = _world(bpy, rig, bones, range(1, 41))
        if target == "layer":
            adt = rig.animation_data
            assert adt.action is None
            assert [t.name for t in adt.nla_tracks][-2:] == ["Spacewarp Source", "Spacewarp"]
            assert _keys(adt.nla_tracks["Spacewarp Source"].strips[0].action) == imported
    _assert_close(worlds["layer"], worlds["action"], 1e-4, 0.01, "batch influence 1")


def _layer_fcurves(ob) -> list:
    from bpy_extras.anim_utils import action_get_channelbag_for_slot

    strip = ob.animation_data.nla_tracks["Spacewarp"].strips[0]
    return list(action_get_channelbag_for_slot(strip.action, strip.action_slot).fcurves)


def _keyed_prop(bpy, scene):
    """A prop keyed at frames 1, 10 and 20 (location only) in a 1..20 scene, its
    rotation set (0.3 rad about Z) and never keyed."""
    scene.frame_start, scene.frame_end = 1, 20
    keys = [(1, (0, 0, 0), None), (10, (1, 0.5, 0), None), (20, (2, 0, 0.3), None)]
    prop = keyed_empty(bpy, "Prop", keys)
    prop.rotation_euler = (0.0, 0.0, 0.3)
    return prop


def _turned_lattice(bpy, angle, offset):
    """A lattice built around the Prop, its points turned ``angle`` radians about
    Z around their centre and moved ``offset``: (lattice, centre (3,), turn (3, 3))."""
    from spacewarp_addon.scene.lattice.lattice_object import write_points

    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    lattice = bpy.context.active_object
    rest = kernel_lattice(lattice)
    centre = rest.rest_points.reshape(-1, 3).mean(axis=0)
    c, s = np.cos(angle), np.sin(angle)
    turn = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    moved = (rest.rest_points - centre) @ turn.T + centre + np.asarray(offset)
    write_points(lattice, rest.with_points(moved))
    return lattice, centre, turn


def test_a_prop_layer_fades_keys_cancels_and_refuses_what_it_cannot_layer(empty_scene):
    import bpy

    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.session import start_bake

    frames = range(1, 21)
    prop = _keyed_prop(bpy, empty_scene)  # its rotation never keyed: a base keeps it
    lattice, centre, turn = _turned_lattice(bpy, 0.2, (0.0, 0.4, 0.2))
    source = played_matrices(bpy, prop, frames)
    adt = prop.animation_data
    action = adt.action

    # A cancelled bake (Esc) leaves everything as it was.
    steps = start_bake(bpy.context, lattice, BakeSettings(target="LAYER"))
    next(steps)
    steps.close()
    assert adt.action == action and len(adt.nla_tracks) == 0
    assert not any(a.name.endswith("spacewarp_work") for a in bpy.data.actions)

    assert bpy.ops.spacewarp.bake(lattice=lattice.name, target="LAYER") == {"FINISHED"}
    warped = played_matrices(bpy, prop, frames)
    expected = (source[:, :3, 3] - centre) @ turn.T + centre + np.array([0.0, 0.4, 0.2])
    np.testing.assert_allclose(warped[:, :3, 3], expected, atol=1e-5)
    assert "rotation_euler" in {fc.data_path for fc in _layer_fcurves(prop)}
    strip = adt.nla_tracks["Spacewarp"].strips[0]
    strip.influence = 0.5  # a still lattice: halfway positions at one half
    half = played_matrices(bpy, prop, frames)
    np.testing.assert_allclose(half[:, :3, 3], (source + warped)[:, :3, 3] / 2, atol=1e-6)
    strip.influence = 0.0
    np.testing.assert_allclose(played_matrices(bpy, prop, frames), source, atol=1e-6)
    strip.influence = 1.0
    adt.nla_tracks["Spacewarp"].mute = True
    np.testing.assert_allclose(played_matrices(bpy, prop, frames), source, atol=1e-6)
    adt.nla_tracks["Spacewarp"].mute = False
    strip.influence = 0.0
    # The influence can be keyed: the warp fades in.
    strip.keyframe_insert("influence", frame=1)
    strip.influence = 1.0
    strip.keyframe_insert("influence", frame=20)
    faded = played_matrices(bpy, prop, frames)
    np.testing.assert_allclose(faded[0], source[0], atol=1e-6)
    np.testing.assert_allclose(faded[-1], warped[-1], atol=1e-6)

    # An Action bake over the layer is refused, changing nothing.
    with pytest.raises(RuntimeError, match="under Spacewarp layers"):
        bpy.ops.spacewarp.bake(lattice=lattice.name)
    assert adt.action is None
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert tuple(prop.rotation_euler) == pytest.approx((0.0, 0.0, 0.3), abs=1e-7)

    # A source that is an NLA stack is refused with the strip's name.
    other = bpy.data.actions.new("Other")
    track = adt.nla_tracks.new()
    track.strips.new("Walk strip", 1, other)
    with pytest.raises(RuntimeError, match="NLA strip 'Walk strip'"):
        bpy.ops.spacewarp.bake(lattice=lattice.name, target="LAYER")
    assert adt.action == action and [t.name for t in adt.nla_tracks] == [track.name]


def test_a_layer_bake_failing_on_its_second_object_leaves_both_as_they_were(
    empty_scene, monkeypatch, addon
):
    import sys

    import bpy

    from scenes import chain_armature

    from spacewarp_addon.scene.blender.actions import channelbag

    scene = empty_scene
    scene.frame_start, scene.frame_end = 1, 40
    rig = chain_armature(bpy, "Chain", np.random.default_rng(1))
    keys = [(1, (0, 0, 0), (0, 0, 0)), (20, (1, 1, 0), (0, 0.3, 0)), (40, (2, 0, 1), (0, 0, 0))]
    prop = keyed_empty(bpy, "Prop", keys)
    assert bpy.ops.spacewarp.build_lattice(controls="Chain:bone0;Prop") == {"FINISHED"}
    lattice = bpy.context.active_object
    bend_lattice(lattice, np.random.default_rng(2), amount=0.3)
    before = {
        ob.name: (ob.animation_data.action, _keys(ob.animation_data.action)) for ob in (rig, prop)
    }
    actions = set(bpy.data.actions)

    layer_module = sys.modules[addon.__name__ + ".scene.bake.layer"]
    original = layer_module.finish
    calls = []

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("injected failure")
        return original(*args, **kwargs)

    monkeypatch.setattr(layer_module, "finish", failing)
    with pytest.raises(RuntimeError, match="injected failure"):
        bpy.ops.spacewarp.bake(lattice=lattice.name, target="LAYER")
    assert len(calls) == 2
    for ob in (rig, prop):
        action, keys_before = before[ob.name]
        assert ob.animation_data.action == action and len(ob.animation_data.nla_tracks) == 0
        assert _keys(action) == keys_before
        assert channelbag(ob, create=False) is not None
    assert set(bpy.data.actions) == actions


def test_an_all_frames_layer_is_the_working_copy_turned_into_the_change(rigify_walk):
    import bpy

    from bpy_extras.anim_utils import action_get_channelbag_for_slot

    rig = rigify_walk
    adt = rig.animation_data
    bones = RIGIFY_CONTROLS
    frames = range(1, 49)
    source_action = adt.action
    source_keys = _keys(source_action)
    lattice = build_spacewarp(bpy, bones)
    bend_lattice(lattice, np.random.default_rng(24), amount=0.3)
    diagonal = kernel_lattice(lattice).diagonal
    source = _world(bpy, rig, bones, frames)
    actions_before = set(bpy.data.actions)

    bake = bpy.ops.spacewarp.bake
    assert bake(lattice=lattice.name, target="LAYER", mode="ALL_FRAMES") == {"FINISHED"}
    assert _keys(source_action) == source_keys
    strip = _layer_strip(rig)
    change = strip.action
    assert change.get("spacewarp_layer") == lattice and len(change.slots) == 1
    # The layer's own marks (its lattice, its track's name), nothing of the source's.
    assert set(change.keys()) == {"spacewarp_layer", "spacewarp_track_name"}
    made = set(bpy.data.actions) - actions_before
    assert made == {change} | {
        t.strips[0].action for t in adt.nla_tracks if t.name.endswith("Base")
    }
    # Only the channels the warp changed, each keyed on every frame of the range.
    bag = action_get_channelbag_for_slot(change, strip.action_slot)
    assert len(bag.fcurves)
    assert all(any(f'"{b}"' in fc.data_path for b in bones) for fc in bag.fcurves)
    for fc in bag.fcurves:
        keyed = {round(k.co[0]) for k in fc.keyframe_points}
        assert set(frames) <= keyed, fc.data_path
    layered = _world(bpy, rig, bones, frames)
    strip.influence = 0.0
    _assert_close(_world(bpy, rig, bones, frames), source, 1e-6, 1e-4, "influence 0")
    strip.influence = 1.0
    adt.nla_tracks["Spacewarp"].mute = True
    _assert_close(_world(bpy, rig, bones, frames), source, 1e-6, 1e-4, "muted")
    adt.nla_tracks["Spacewarp"].mute = False

    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert set(bpy.data.actions) == actions_before and len(adt.nla_tracks) == 0
    assert bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    _assert_close(layered, _world(bpy, rig, bones, frames), 1e-5 * diagonal, 0.01, "influence 1")


def test_apply_layer_under_or_over_another_keeps_the_stack_and_revert_gives_the_source(
    rigify_walk,
):
    import bpy

    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.bake.layer import apply_layer

    rig = rigify_walk
    adt = rig.animation_data
    source_action = adt.action
    source_keys = _keys(source_action)
    bones = RIGIFY_CONTROLS
    frames = range(1, 49, 3)
    actions_before = set(bpy.data.actions)
    first = build_spacewarp(bpy, bones)
    bend_lattice(first, np.random.default_rng(11), amount=0.3)
    second = build_spacewarp(bpy, bones[:3])
    bend_lattice(second, np.random.default_rng(12), amount=0.3)
    bake = bpy.ops.spacewarp.bake
    assert bake(lattice=first.name, target="LAYER") == {"FINISHED"}
    one = _world(bpy, rig, bones, frames)
    assert bake(lattice=second.name, target="LAYER") == {"FINISHED"}
    two = _world(bpy, rig, bones, frames)

    # The top layer merged: quaternions do not commute, the first stays over it
    # (merged within tight tolerances: the commutator alone is some 0.1 deg here).
    tight = BakeSettings(location_tolerance=1e-5, rotation_tolerance=0.001)
    assert apply_layer(second, tight) == 1
    names = [t.name for t in adt.nla_tracks]
    assert names[-2:] == ["Spacewarp Source", "Spacewarp"] and adt.action is None
    assert adt.nla_tracks["Spacewarp"].strips[0].action["spacewarp_layer"] == first
    assert _keys(source_action) != source_keys
    _assert_close(_world(bpy, rig, bones, frames), two, 1e-4, 0.005, "top applied")
    assert bpy.ops.spacewarp.revert(lattice=second.name) == {"FINISHED"}
    assert _keys(source_action) == source_keys and adt.action is None
    _assert_close(_world(bpy, rig, bones, frames), one, 1e-6, 1e-3, "top reverted")

    # The bottom layer merged: the second, baked over it, stays on top.
    assert bake(lattice=second.name, target="LAYER") == {"FINISHED"}
    two = _world(bpy, rig, bones, frames)
    assert bpy.ops.spacewarp.apply_layer(lattice=first.name) == {"FINISHED"}
    assert adt.nla_tracks["Spacewarp"].strips[0].action["spacewarp_layer"] == second
    _assert_close(_world(bpy, rig, bones, frames), two, 2e-3, 0.2, "bottom applied")
    assert bpy.ops.spacewarp.revert(lattice=first.name) == {"FINISHED"}
    assert _keys(source_action) == source_keys
    assert bpy.ops.spacewarp.revert(lattice=second.name) == {"FINISHED"}
    assert len(adt.nla_tracks) == 0 and adt.action == source_action
    assert {a for a in bpy.data.actions if not a.use_fake_user} <= actions_before


def test_simplify_baked_channels_reduces_the_layers_keys_and_leaves_the_source(rigify_walk):
    import bpy

    rig = rigify_walk
    adt = rig.animation_data
    bones = RIGIFY_CONTROLS
    frames = range(1, 49)
    source_keys = _keys(adt.action)
    lattice = build_spacewarp(bpy, bones)
    bend_lattice(lattice, np.random.default_rng(7), amount=0.3)
    bake = bpy.ops.spacewarp.bake
    assert bake(lattice=lattice.name, target="LAYER", mode="ALL_FRAMES") == {"FINISHED"}
    change_bag = _layer_strip(rig).action.layers[0].strips[0].channelbags[0]
    before = sum(len(fc.keyframe_points) for fc in change_bag.fcurves)
    layered = _world(bpy, rig, bones, frames)

    simplify = bpy.ops.spacewarp.simplify
    assert simplify(scope="LATTICE", lattice=lattice.name, tolerance=1e-4) == {"FINISHED"}
    after = sum(len(fc.keyframe_points) for fc in change_bag.fcurves)
    assert after < before / 2
    assert _keys(rig.animation_data.nla_tracks["Spacewarp Source"].strips[0].action) == source_keys
    # Within the tolerances asked (0.1 mm on each value, 0.1 degrees a rotation).
    _assert_close(_world(bpy, rig, bones, frames), layered, 1e-3, 0.3, "simplified")


def test_a_base_track_only_where_it_holds_something_over_the_source(empty_scene):
    import bpy

    frames = range(1, 21)
    prop = _keyed_prop(bpy, empty_scene)
    adt = prop.animation_data
    action = adt.action
    source = played_matrices(bpy, prop, frames)
    actions_before = set(bpy.data.actions)

    # A translation changes the keyed location only: no base under the layer.
    slide, _, _ = _turned_lattice(bpy, 0.0, (0.0, 0.4, 0.2))
    assert bpy.ops.spacewarp.bake(lattice=slide.name, target="LAYER") == {"FINISHED"}
    assert [t.name for t in adt.nla_tracks] == ["Spacewarp Source", "Spacewarp"]
    slid = played_matrices(bpy, prop, frames)
    np.testing.assert_allclose(slid[:, :3, 3], source[:, :3, 3] + [0.0, 0.4, 0.2], atol=1e-5)

    # A turn animates the rotation the source never keyed: its base, right over the source.
    turn, _, _ = _turned_lattice(bpy, 0.2, (0.0, 0.0, 0.0))
    assert bpy.ops.spacewarp.bake(lattice=turn.name, target="LAYER") == {"FINISHED"}
    names = [t.name for t in adt.nla_tracks]
    assert names == [
        "Spacewarp Source",
        "Spacewarp Base",
        f"Spacewarp {slide.name}",
        f"Spacewarp {turn.name}",
    ]
    base = adt.nla_tracks["Spacewarp Base"].strips[0].action
    assert {fc.data_path for fc in base.layers[0].strips[0].channelbags[0].fcurves} == {
        "rotation_euler"
    }
    turned = played_matrices(bpy, prop, frames)
    assert np.abs(turned - slid).max() > 1e-2
    adt.nla_tracks[f"Spacewarp {turn.name}"].mute = True
    np.testing.assert_allclose(played_matrices(bpy, prop, frames), slid, atol=1e-6)
    adt.nla_tracks[f"Spacewarp {slide.name}"].mute = True
    np.testing.assert_allclose(played_matrices(bpy, prop, frames), source, atol=1e-6)

    for lattice in (slide, turn):
        assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert len(adt.nla_tracks) == 0 and adt.action == action
    assert set(bpy.data.actions) == actions_before
    np.testing.assert_allclose(played_matrices(bpy, prop, frames), source, atol=1e-6)


def test_the_batch_refuses_variations_as_layers_saying_why(tmp_path):
    import subprocess
    import sys

    batch = Path(__file__).resolve().parent.parent / "scripts" / "spacewarp_batch.py"
    output = tmp_path / "crowd.blend"
    result = subprocess.run(
        [sys.executable, str(batch), str(KICK), "--frames", "1:20", "--variations", "2"]
        + ["--target", "layer", "-o", str(output)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2, result.stderr[-3000:]
    message = result.stderr.strip().splitlines()[-1]
    assert "a variation is a whole action of its own" in message
    assert "--target action" in message
    assert not output.exists()


def test_an_all_frames_layer_over_a_noise_modifier_plays_the_action_bake(empty_scene):
    import bpy

    from spacewarp_addon.scene.blender.actions import channelbag
    from spacewarp_addon.scene.lattice.lattice_object import write_points

    scene = empty_scene
    scene.frame_start, scene.frame_end = 1, 20
    frames = range(1, 21)
    keys = [(1, (0, 0, 0), (0, 0, 0)), (10, (1, 0.5, 0), (0, 0, 0.2)), (20, (2, 0, 0.3), (0, 0, 0))]
    prop = keyed_empty(bpy, "Prop", keys)
    noise = channelbag(prop, create=False).fcurves.find("location", index=0).modifiers.new("NOISE")
    noise.strength = 0.5
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    lattice = bpy.context.active_object
    rest = kernel_lattice(lattice)
    write_points(lattice, rest.with_points(rest.rest_points * 1.2 + [0.0, 0.3, 0.0]))
    source = played_matrices(bpy, prop, frames)

    bake = bpy.ops.spacewarp.bake
    assert bake(lattice=lattice.name, target="LAYER", mode="ALL_FRAMES") == {"FINISHED"}
    layered = played_matrices(bpy, prop, frames)
    assert not any(len(fc.modifiers) for fc in _layer_fcurves(prop))  # noise plays once
    prop.animation_data.nla_tracks["Spacewarp"].mute = True
    np.testing.assert_allclose(played_matrices(bpy, prop, frames), source, atol=1e-6)
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    assert bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    np.testing.assert_allclose(layered, played_matrices(bpy, prop, frames), atol=1e-5)
