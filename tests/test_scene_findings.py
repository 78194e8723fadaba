"""A new user's findings in real Blender: keyed presets keep their timing,
locked F-curves are not written, the report's errors say what they bound."""

import json

import numpy as np
import pytest
from scenes import keyed_empty

from spacewarp_addon.kernel.preset import Preset
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

pytestmark = pytest.mark.blender


def _prop_lattice(bpy, frames=48):
    """An empty keyed over frames 1 to ``frames`` and its Spacewarp lattice."""
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, frames
    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (frames, (2, 1, 0.5), (0.3, 0.2, 1.0))])
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    return next(ob for ob in bpy.data.objects if ob.type == "LATTICE")


def _key_lattice(lattice, keys):
    """Key every point of the lattice at (frame, lift) pairs: z raised by lift * x."""
    rest = [p.co_deform.copy() for p in lattice.data.points]
    for frame, lift in keys:
        for point, r in zip(lattice.data.points, rest, strict=True):
            point.co_deform.z = r.z + lift * r.x
            point.keyframe_insert("co_deform", frame=frame)
    return rest


def _points_at(bpy, lattice, frames):
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(int(frame), subframe=float(frame) % 1.0)
        out.append(kernel_lattice(lattice, bpy.context.evaluated_depsgraph_get()).points)
    return np.array(out)


def test_a_keyed_lattice_saved_as_a_preset_keeps_its_key_times(empty_scene, tmp_path):
    import bpy

    lattice = _prop_lattice(bpy)
    keys = ((1, 0.0), (20, 0.0), (22, 0.3), (24, 0.0), (48, 0.0))
    rest = _key_lattice(lattice, keys)
    path = tmp_path / "quick_hit.json"
    assert bpy.ops.spacewarp.save_preset(filepath=str(path), lattice=lattice.name) == {"FINISHED"}
    document = json.loads(path.read_text())
    np.testing.assert_allclose(
        [key["time"] for key in document["keys"]], [(f - 1) / 47 for f, _ in keys], atol=1e-12
    )
    frames = np.arange(1, 49, 0.5)
    before = _points_at(bpy, lattice, frames)
    # Loaded back onto the same lattice, cleared: the same warp at every half frame.
    lattice.data.animation_data_clear()
    for point, r in zip(lattice.data.points, rest, strict=True):
        point.co_deform = r
    assert bpy.ops.spacewarp.load_preset(filepath=str(path), lattice=lattice.name) == {"FINISHED"}
    after = _points_at(bpy, lattice, frames)
    assert np.abs(after - before).max() < 1e-5  # was 0.21 m at frame 22 with 9 even keys


def test_a_preset_of_more_keys_than_its_limit_is_thinned_and_says_how_far(empty_scene, monkeypatch):
    import bpy

    import spacewarp_addon.scene.lattice.presets as presets

    lattice = _prop_lattice(bpy, frames=30)
    _key_lattice(lattice, [(f, 0.1 * np.sin(f)) for f in range(1, 31)])
    monkeypatch.setattr(presets, "MAX_KEYS", 10)  # 30 keys over a limit of 10
    preset, note = presets.keyed_preset(bpy.context, lattice)
    assert len(preset.times) == 10 and preset.times[0] == 0.0 and preset.times[-1] == 1.0
    assert "30 keyed frames" in note and "10 of them" in note
    # The stated distance is the largest one at the lattice's own keys.
    points = _points_at(bpy, lattice, range(1, 31))
    box = kernel_lattice(lattice)
    rest = box.with_points(box.rest_points)
    kept = np.array([preset.applied(rest, (f - 1) / 29).points for f in range(1, 31)])
    stated = float(note.split("up to ")[1].split(" mm")[0])
    measured = np.linalg.norm(kept - points, axis=-1).max() * 1000
    assert measured > 1.0 and abs(stated - measured) < 0.01 * measured + 1e-3


def test_save_preset_adds_the_json_extension(empty_scene, tmp_path):
    import bpy

    lattice = _prop_lattice(bpy)
    path = tmp_path / "no_extension"
    assert bpy.ops.spacewarp.save_preset(filepath=str(path), lattice=lattice.name) == {"FINISHED"}
    assert not path.exists()
    Preset.from_json((tmp_path / "no_extension.json").read_text())


def test_bake_does_not_write_fcurves_locked_in_the_graph_editor(empty_scene, capfd):
    import bpy

    from scenes import bend_lattice, fcurve_snapshot

    from spacewarp_addon.scene.bake.simplify import object_fcurves

    lattice = _prop_lattice(bpy)
    prop = bpy.data.objects["Prop"]
    for fcurve in object_fcurves(prop):
        fcurve.lock = fcurve.data_path == "location"
    before = fcurve_snapshot(prop)
    bend_lattice(lattice, np.random.default_rng(71), amount=0.3)
    capfd.readouterr()
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    said = capfd.readouterr().out
    after = fcurve_snapshot(prop)
    for key in before:
        if key[0] == "location":
            np.testing.assert_array_equal(after[key], before[key], err_msg=str(key))
    assert any(not np.array_equal(after[k], before[k]) for k in before if k[0] == "rotation_euler")
    assert "Warning:" in said and "limited (distance from the target): Prop" in said, said
    notes = "F-curves locked in the Graph Editor are not written: location[0], location[1]"
    assert notes in lattice.spacewarp.report


def test_a_bake_that_changes_nothing_keeps_no_source_copy(empty_scene):
    import bpy

    lattice = _prop_lattice(bpy)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    assert "nothing changed" in lattice.spacewarp.report
    assert not [a.name for a in bpy.data.actions if a.name.endswith(".spacewarp_source")]
    assert len(lattice.spacewarp.sources) == 0
    # A bake that does write keeps its copy, and Revert gives the source back.
    from scenes import bend_lattice

    bend_lattice(lattice, np.random.default_rng(72), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    assert [a.name for a in bpy.data.actions if a.name.endswith(".spacewarp_source")]
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}


def test_revert_without_its_lattice_names_the_source_copy(empty_scene):
    import bpy

    from scenes import bend_lattice

    lattice = _prop_lattice(bpy)
    bend_lattice(lattice, np.random.default_rng(73), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    bpy.data.objects.remove(lattice)
    bpy.context.view_layer.objects.active = bpy.data.objects["Prop"]
    with pytest.raises(RuntimeError, match="not a Spacewarp lattice") as error:
        bpy.ops.spacewarp.revert()
    message = str(error.value)
    copy = bpy.data.objects["Prop"].animation_data.action.name + ".spacewarp_source"
    assert f"'{copy}' still exist" in message and "Action Editor" in message, message


@pytest.mark.parametrize("resolution", [(100, 4, 4), (1, 1, 1), (4, 65, 4)])
def test_build_lattice_refuses_a_resolution_out_of_range(empty_scene, resolution):
    import bpy

    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 10
    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (10, (2, 1, 0.5), (0.3, 0.2, 1.0))])
    with pytest.raises(RuntimeError, match="2 to 64 points along each axis"):
        bpy.ops.spacewarp.build_lattice(controls="Prop", resolution=resolution)
    assert not [ob for ob in bpy.data.objects if ob.type == "LATTICE"]


def _positions(bpy, ob, frames):
    """(S, 3) world positions of ``ob`` at (sub)frames."""
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(int(frame), subframe=float(frame) % 1.0)
        out.append(np.array(ob.matrix_world)[:3, 3])
    return np.array(out)


def test_simplify_keeps_the_position_within_its_tolerance_between_frames(empty_scene):
    """Simplify's tolerance is the largest distance (not per axis) from the warped
    motion, at frames and quarter frames, and the report says what it got."""
    import bpy

    from spacewarp_addon.kernel import deform

    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    rng = np.random.default_rng(0)
    keyed_empty(bpy, "Prop", [(f, tuple(rng.uniform(-1, 1, 3)), None) for f in range(1, 41, 5)])
    prop = bpy.data.objects["Prop"]
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    for point in lattice.data.points:
        point.co_deform.x += 0.3 * point.co_deform.y**2 - 0.075
        point.co_deform.z += 0.05 * point.co_deform.y
    frames = np.arange(1, 40.01, 0.25)
    box = kernel_lattice(lattice, interpolation=lattice.spacewarp.interpolation)
    warped = deform(box, _positions(bpy, prop, frames))
    tolerance = 0.001
    assert bpy.ops.spacewarp.bake(
        lattice=lattice.name, mode="ALL_FRAMES", simplify=True, location_tolerance=tolerance
    ) == {"FINISHED"}
    error = np.linalg.norm(_positions(bpy, prop, frames) - warped, axis=-1)
    assert error.max() <= tolerance * 1.02, error.max()  # was 5.6 mm (and 1.04 vs its bake)
    stated = float(lattice.spacewarp.report.split("largest curve error ")[1].split(" mm")[0])
    assert stated <= tolerance * 1000 and abs(stated - error.max() * 1000) < 0.05
    from scenes import fcurve_snapshot

    keys = sum(len(v) for k, v in fcurve_snapshot(prop).items() if k[0] == "location")
    assert keys < 3 * 40 // 2  # simplified: fewer than half the frames keyed


def _angles(a, b):
    """Degrees between the rotations of world matrices (..., 4, 4), scale aside."""
    a = a[..., :3, :3] / np.linalg.norm(a[..., :3, :3], axis=-2)[..., None, :]
    b = b[..., :3, :3] / np.linalg.norm(b[..., :3, :3], axis=-2)[..., None, :]
    cos = (np.trace(np.swapaxes(a, -1, -2) @ b, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_the_simplified_rotation_error_is_against_the_warped_motion(empty_scene):
    """A BVH clip keyed LINEAR, fast between frames: Simplify fits the warp of the
    motion as it plays between frames (not the every-frame Bezier curve, 2 deg
    away from it), and the report's angle is that curve's, within tolerance."""
    from pathlib import Path

    import bpy

    from spacewarp_addon.kernel import warp_matrices

    clip = Path(__file__).parent / "data" / "mh_zombieWalk1.bvh"
    bpy.ops.import_anim.bvh(filepath=str(clip))
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 31
    assert bpy.ops.spacewarp.build_lattice(controls=f"{rig.name}:Root") == {"FINISHED"}
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    for point in lattice.data.points:
        point.co_deform.x += 0.3 * point.co_deform.y**2
    frames = np.arange(1, 31.01, 0.25)
    root = rig.pose.bones["Root"]

    def world():
        out = []
        for frame in frames:
            bpy.context.scene.frame_set(int(frame), subframe=float(frame) % 1.0)
            out.append(np.array(rig.matrix_world) @ np.array(root.matrix))
        return np.array(out)

    box = kernel_lattice(lattice, interpolation=lattice.spacewarp.interpolation)
    warped = warp_matrices(box, world()).matrices
    assert bpy.ops.spacewarp.bake(
        lattice=lattice.name, mode="ALL_FRAMES", simplify=True, rotation_tolerance=0.1
    ) == {"FINISHED"}
    error = _angles(world(), warped)
    assert error.max() <= 0.1 * 1.05, error.max()
    summary = lattice.spacewarp.report.splitlines()[0]
    stated = float(summary.split(" mm, ")[1].split(" deg")[0])
    assert stated <= 0.1 and abs(stated - error.max()) < 0.01, summary  # said 1.99 deg
