"""Pins and Follow Path in real Blender: a control pinned at a frame ends there
after the bake, conflicting pins key the lattice, a walk follows a curve."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import WALK, PanelRecorder
from scenes import assert_bake_matches_warp, keyed_empty

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parent.parent


def _walk(bpy, frames=(2, 201), **options):
    bpy.ops.import_anim.bvh(filepath=str(WALK), update_scene_fps=True)
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = frames
    controls = f"{rig.name}:Hips"
    assert bpy.ops.spacewarp.build_lattice(controls=controls, **options) == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    return rig, lattice


def _positions(bpy, label, frames):
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture

    return capture(bpy.context, [ControlRef.parse(label)], frames).world_matrices()[:, 0, :3, 3]


def test_a_pinned_root_ends_where_it_is_pinned(empty_scene, tmp_path):
    import bpy

    from spacewarp_addon.scene.lattice.pins import stored_pins

    rig, lattice = _walk(bpy, plants=False)
    scene = bpy.context.scene
    hips = f"{rig.name}:Hips"
    frames = range(2, 202)
    source = _positions(bpy, hips, frames)
    scene.frame_set(100)
    scene.cursor.location = source[98] + np.array([3.0, 5.0, 1.0])
    bpy.context.view_layer.objects.active = lattice
    assert bpy.ops.spacewarp.add_pin(control=hips, to_cursor=True) == {"FINISHED"}
    assert bpy.ops.spacewarp.solve_pins() == {"FINISHED"}
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    baked = _positions(bpy, hips, frames)
    assert np.linalg.norm(baked[98] - np.array(scene.cursor.location)) < 1e-4
    # Local in space and time: the ends of the walk, a cell and more away, move
    # far less than the pinned frame.
    moved = np.linalg.norm(baked - source, axis=1)
    assert moved[0] < 0.3 * moved[98] and moved[-1] < 0.3 * moved[98]
    # A true warp of the solved lattice, saved with the file with its pins.
    path = str(tmp_path / "pinned.blend")
    name = lattice.name
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    lattice = bpy.data.objects[name]
    (pin,) = stored_pins(lattice.spacewarp)
    assert pin.control == hips and pin.frame == 100

    bpy.context.view_layer.objects.active = lattice
    panel = PanelRecorder()
    bpy.types.VIEW3D_PT_spacewarp.draw(panel, bpy.context)
    assert ("list", "SPACEWARP_UL_pins", "pins", 1) in panel.calls
    assert ("operator", "spacewarp.solve_pins") in panel.calls
    np.testing.assert_allclose(pin.target, source[98] + [3.0, 5.0, 1.0], atol=1e-5)
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    np.testing.assert_allclose(_positions(bpy, hips, frames), source, atol=1e-5)


def test_a_moved_rigify_control_pins_where_it_was_moved(rigify_steps):
    import bpy

    rig = rigify_steps
    names = ("torso", "hand_ik.L", "foot_ik.L", "foot_ik.R")
    assert bpy.ops.spacewarp.build_lattice(controls=";".join(f"rig:{n}" for n in names)) == {
        "FINISHED"
    }
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    scene = bpy.context.scene
    scene.frame_set(20)
    hand = rig.pose.bones["hand_ik.L"]
    hand.location = (np.array(hand.location) + [0.0, 0.0, 0.15]).tolist()  # moved in the viewport
    bpy.context.view_layer.update()
    moved = (np.array(rig.matrix_world) @ np.array(hand.matrix))[:3, 3]
    assert bpy.ops.spacewarp.add_pin(lattice=lattice.name, control="rig:hand_ik.L") == {"FINISHED"}
    scene.frame_set(20)  # the animation takes the hand back
    assert bpy.ops.spacewarp.solve_pins(lattice=lattice.name) == {"FINISHED"}
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    after = _positions(bpy, "rig:hand_ik.L", [20])[0]
    assert np.linalg.norm(after - moved) < 1e-4


def test_pins_one_still_lattice_cannot_meet_key_the_lattice(empty_scene):
    import bpy

    from spacewarp_addon.scene.lattice.pins import stored_pins

    # A prop that stands at one place from frame 10 to 40, and moves elsewhere.
    keys = [(1, (0, 0, 0), (0, 0, 0)), (10, (1, 0, 0), (0, 0, 0)), (40, (1, 0, 0), (0, 0, 0)),
            (50, (2, 1, 0), (0, 0, 0))]  # fmt: skip
    keyed_empty(bpy, "Prop", keys)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 50
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    settings = lattice.spacewarp
    scene = bpy.context.scene
    bpy.context.view_layer.objects.active = lattice
    for frame, target in ((10, (1.0, 0.3, 0.0)), (40, (1.0, -0.3, 0.0))):
        scene.frame_set(frame)
        scene.cursor.location = target
        assert bpy.ops.spacewarp.add_pin(control="Prop", to_cursor=True) == {"FINISHED"}
    # One still lattice: the same point cannot go both ways; each miss reported.
    settings.still_lattice = True
    assert bpy.ops.spacewarp.solve_pins() == {"FINISHED"}
    from spacewarp_addon.scene.lattice.pins import solve_lattice

    still = solve_lattice(bpy.context, lattice)
    np.testing.assert_allclose(still.residuals, [0.3, 0.3], atol=1e-3)
    assert not still.met and not still.keyed_frames
    # Keyed: each pin met at its own frame.
    settings.still_lattice = False
    keyed = solve_lattice(bpy.context, lattice)
    assert keyed.keyed_frames == [10, 40] and keyed.met
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    for pin in stored_pins(settings):
        got = _positions(bpy, "Prop", [pin.frame])[0]
        assert np.linalg.norm(got - np.array(pin.target)) < 1e-4
    # A true warp of the keyed lattice: an independent FFD of it at every frame.
    assert_bake_matches_warp(bpy, lattice)


def _quarter_circle(source, points=40):
    travel = np.linalg.norm(np.diff(source[:, :2], axis=0), axis=1).sum()
    forward = (source[-1, :2] - source[0, :2]) / np.linalg.norm(source[-1, :2] - source[0, :2])
    side = np.array([-forward[1], forward[0]])
    radius = travel / (np.pi / 2)
    angle = np.linspace(0, np.pi / 2, points)
    path = np.zeros((points, 3))
    path[:, :2] = (
        source[0, :2]
        + radius * np.sin(angle)[:, None] * forward
        + radius * (1 - np.cos(angle))[:, None] * side
    )
    return path


def test_a_straight_walk_follows_a_curve(empty_scene):
    import bpy

    from spacewarp_addon.scene.lattice.pins import stored_pins

    rig, lattice = _walk(bpy, (2, 301), resolution=(4, 8, 4), plants=False)
    hips = f"{rig.name}:Hips"
    frames = range(2, 302)
    source = _positions(bpy, hips, frames)
    path = _quarter_circle(source)
    curve = bpy.data.curves.new("Path", "CURVE")
    spline = curve.splines.new("POLY")
    spline.points.add(len(path) - 1)
    for point, co in zip(spline.points, path, strict=True):
        point.co = (*co, 1.0)
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Path", curve))
    assert bpy.ops.spacewarp.follow_path(lattice=lattice.name, curve="Path") == {"FINISHED"}
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    baked = _positions(bpy, hips, frames)
    pins = stored_pins(lattice.spacewarp)
    # A path pin for every other lattice point along the travel (13 for a quarter turn).
    assert len(pins) == lattice.data.points_v // 2 + 1 >= 7 and all(p.path for p in pins)
    for pin in pins:
        assert np.linalg.norm(baked[pin.frame - 2] - np.array(pin.target)) < 1e-4
    assert_bake_matches_warp(bpy, lattice)
    # It turned a quarter: the walk now ends heading sideways, near the curve's end.
    start_dir = source[-1, :2] - source[0, :2]
    end_dir = baked[-1, :2] - baked[-40, :2]
    cos = start_dir @ end_dir / np.linalg.norm(start_dir) / np.linalg.norm(end_dir)
    assert abs(cos) < 0.35
    assert np.linalg.norm(baked[-1, :2] - path[-1, :2]) < 0.1 * np.linalg.norm(start_dir)

    # Smooth: the root's jerk at most twice the source's.
    def jerk(p):
        return np.linalg.norm(np.diff(p, 2, axis=0), axis=1).max()

    assert jerk(baked) <= 2.0 * jerk(source)
    # A second Follow Path replaces the first one's pins.
    assert bpy.ops.spacewarp.follow_path(lattice=lattice.name, curve="Path", step=50) == {
        "FINISHED"
    }
    assert len(stored_pins(lattice.spacewarp)) == len(range(0, 300, 50)) + 1


def test_bad_pins_change_nothing(empty_scene):
    import bpy

    rig, lattice = _walk(bpy, plants=False)
    bpy.context.view_layer.objects.active = lattice
    before = [tuple(p.co_deform) for p in lattice.data.points]
    with pytest.raises(RuntimeError, match="no pins: add one first"):
        bpy.ops.spacewarp.solve_pins()
    bpy.context.scene.frame_set(400)
    with pytest.raises(RuntimeError, match="outside the lattice's frames 2 to 201"):
        bpy.ops.spacewarp.add_pin(control=f"{rig.name}:Hips")
    with pytest.raises(RuntimeError, match="not a control of"):
        bpy.ops.spacewarp.add_pin(control=f"{rig.name}:Spine")
    with pytest.raises(RuntimeError, match="expected a curve object"):
        bpy.ops.spacewarp.follow_path(curve="Nothing")
    assert [tuple(p.co_deform) for p in lattice.data.points] == before
    assert not len(lattice.spacewarp.pins)


def test_the_batch_pins_and_follows_points(tmp_path, addon):
    import bpy

    from conftest import batch

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(WALK))
    source = _positions(bpy, "cmu_12_03_walk:Hips", range(2, 151))
    target = source[58] + [2.0, 3.0, 0.0]
    spec = f"cmu_12_03_walk:Hips@60={target[0]},{target[1]},{target[2]}"
    out, report = tmp_path / "pinned.blend", tmp_path / "pinned.json"
    common = ["--preset", ROOT / "demo" / "curve_walk.json", "--frames", "2:150",
              "--bake", "all-frames", "--plants", "off"]  # fmt: skip
    result = batch(WALK, *common, "--pin", spec, "-o", out, "--report", report)
    assert result.returncode == 0, result.stderr[-3000:]
    document = json.loads(report.read_text())
    (pin,) = document["pins"]["pins"]
    assert pin["control"] == "cmu_12_03_walk:Hips" and pin["frame"] == 60
    assert pin["residual"] < 1e-4
    bpy.ops.wm.open_mainfile(filepath=str(out))
    got = _positions(bpy, "cmu_12_03_walk:Hips", [60])[0]
    assert np.linalg.norm(got - target) < 1e-4
    # A path from a points file.
    points = tmp_path / "path.json"
    points.write_text(json.dumps(_quarter_circle(source, 20).tolist()))
    followed = batch(WALK, *common, "--follow-points", points, "-o", tmp_path / "f.blend",
                     "--report", tmp_path / "f.json")  # fmt: skip
    assert followed.returncode == 0, followed.stderr[-3000:]
    assert json.loads((tmp_path / "f.json").read_text())["pins"]["pins"]
    # Bad pins: exit 2, nothing written.
    for bad, message in (
        ("cmu_12_03_walk:Hips@900=0,0,0", "outside the frames"),
        ("Nobody@60=0,0,0", "not one of the controls"),
        ("cmu_12_03_walk:Hips@60=nan,0,0", "finite"),
        ("cmu_12_03_walk:Hips=1,2,3", "CONTROL@FRAME=X,Y,Z"),
    ):
        result = batch(WALK, *common, "--pin", bad, "-o", tmp_path / "bad.blend")
        assert result.returncode == 2 and message in result.stderr, (bad, result.stderr[-500:])
        assert not (tmp_path / "bad.blend").exists()
    # More pins at one frame than the preset's 3 x 5 x 3 lattice has points.
    many = [a for i in range(46) for a in ("--pin", f"cmu_12_03_walk:Hips@60={i},0,0")]
    result = batch(WALK, *common, *many, "-o", tmp_path / "bad.blend")
    assert result.returncode == 2 and "give --still-lattice" in result.stderr
    assert not (tmp_path / "bad.blend").exists()


def test_a_preset_keeps_its_pins_in_box_fractions_across_clips(empty_scene, tmp_path):
    import bpy

    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.kernel.preset import Preset
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice
    from spacewarp_addon.scene.lattice.pins import stored_pins

    keyed_empty(bpy, "Small", [(1, (0, 0, 0), (0, 0, 0)), (40, (2, 1, 0.5), (0, 0, 0))])
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    assert bpy.ops.spacewarp.build_lattice(controls="Small") == {"FINISHED"}
    small = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    bpy.context.view_layer.objects.active = small
    bpy.context.scene.frame_set(40)
    bpy.context.scene.cursor.location = (2.0, 1.5, 0.5)  # the end, further aside
    assert bpy.ops.spacewarp.add_pin(control="Small", to_cursor=True) == {"FINISHED"}
    assert bpy.ops.spacewarp.solve_pins() == {"FINISHED"}
    path = str(tmp_path / "aside.json")
    assert bpy.ops.spacewarp.save_preset(filepath=path, lattice=small.name) == {"FINISHED"}
    preset = Preset.from_json(open(path).read())
    (pin,) = preset.pins
    assert pin.control == 0 and pin.time == 1.0
    # A clip ten times bigger and twice as long: its end goes as far aside, relatively.
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 80
    keyed_empty(bpy, "Big", [(1, (0, 0, 0), (0, 0, 0)), (80, (20, 10, 5), (0, 0, 0))])
    assert bpy.ops.spacewarp.build_lattice(controls="Big") == {"FINISHED"}
    big = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    assert bpy.ops.spacewarp.load_preset(filepath=path, lattice=big.name) == {"FINISHED"}
    (placed,) = stored_pins(big.spacewarp)
    assert placed.control == "Big" and placed.frame == 80
    box = kernel_lattice(big)
    expected = (
        box.matrix_world[:3, :3]
        @ (box.box_corner_local + np.array(pin.target) * box.box_extent_local)
        + box.matrix_world[:3, 3]
    )
    np.testing.assert_allclose(placed.target, expected, atol=1e-6)
    assert bpy.ops.spacewarp.bake(lattice=big.name, mode="ALL_FRAMES") == {"FINISHED"}
    assert np.linalg.norm(_positions(bpy, "Big", [80])[0] - expected) < 1e-4
    # A pin of a control the lattice does not have, or a broken pin: refused.
    document = json.loads(open(path).read())
    document["pins"][0]["control"] = 3
    with pytest.raises(InputError, match="index 3, but the lattice has 1 controls"):
        from spacewarp_addon.scene.lattice.presets import apply_preset

        apply_preset(big, Preset.from_dict(document))
    for field, value, message in (
        ("time", 1.5, "expected 0 to 1"),
        ("target", [0, "x", 0], "expected numbers"),
        ("control", -1, "an index from 0"),
        ("weight", 0, "above 0"),
    ):
        broken = json.loads(open(path).read())
        broken["pins"][0][field] = value
        with pytest.raises(InputError, match=message):
            Preset.from_dict(broken)


def test_with_the_preview_on_pins_solve_as_they_are_made_and_edited(empty_scene):
    import bpy

    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (40, (2, 1, 0.5), (0, 0, 0))])
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    bpy.context.view_layer.objects.active = lattice
    lattice.spacewarp.preview = True
    scene = bpy.context.scene
    scene.frame_set(20)
    shown = np.array(bpy.data.objects["Prop"].matrix_world)[:3, 3]
    scene.cursor.location = shown + [0.0, 0.4, 0.0]
    assert bpy.ops.spacewarp.add_pin(control="Prop", to_cursor=True) == {"FINISHED"}
    moved = kernel_lattice(lattice).displacements
    assert np.abs(moved).max() > 0.1  # solved at once
    scene.frame_set(20)
    bpy.context.view_layer.update()
    now = np.array(bpy.data.objects["Prop"].matrix_world)[:3, 3]
    np.testing.assert_allclose(now, shown + [0.0, 0.4, 0.0], atol=1e-4)  # and shown
    lattice.spacewarp.pins[0].target = tuple(shown + [0.0, -0.4, 0.0])  # edited in the panel
    assert kernel_lattice(lattice).displacements[..., 1].mean() < 0
    lattice.spacewarp.preview = False


def test_with_the_preview_on_a_moved_control_is_pinned_not_keyed(empty_scene):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.lattice.pins import stored_pins

    prop = keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (40, (2, 1, 0.5), (0, 0, 0))])
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    keys = [len(fc.keyframe_points) for fc in ControlRef("Prop").transform_fcurves()]
    lattice.spacewarp.preview = True
    scene = bpy.context.scene
    scene.frame_set(20)
    bpy.context.view_layer.update()
    dragged = np.array(prop.location) + [0.0, 0.5, 0.2]
    prop.location = dragged  # as a drag in the viewport sets it
    bpy.context.view_layer.update()
    (pin,) = stored_pins(lattice.spacewarp)
    assert pin.control == "Prop" and pin.frame == 20
    np.testing.assert_allclose(pin.target, dragged, atol=1e-5)
    scene.frame_set(21)
    scene.frame_set(20)  # the preview shows the pinned place, from the lattice
    bpy.context.view_layer.update()
    np.testing.assert_allclose(np.array(prop.matrix_world)[:3, 3], dragged, atol=1e-4)
    assert [len(fc.keyframe_points) for fc in ControlRef("Prop").transform_fcurves()] == keys
    # A second drag at the same frame moves that pin, not a new one.
    prop.location = dragged + [0.1, 0.0, 0.0]
    bpy.context.view_layer.update()
    assert len(stored_pins(lattice.spacewarp)) == 1
    lattice.spacewarp.preview = False


def test_feet_stay_planted_along_a_followed_path(empty_scene):
    import bpy

    from spacewarp_addon.scene.feet.plants import plant_setup_of, stored_contacts

    rig, lattice = _walk(bpy, (2, 301), resolution=(4, 8, 4))
    hips = f"{rig.name}:Hips"
    frames = range(2, 302)
    source = _positions(bpy, hips, frames)
    path = _quarter_circle(source) * [1.0, 1.0, 0.0] + [0.0, 0.0, source[0, 2]]
    feet = [leg.label for leg in plant_setup_of(lattice).legs]
    before = {foot: _positions(bpy, foot, frames) for foot in feet}
    from spacewarp_addon.scene.lattice.paths import follow_path

    report = follow_path(bpy.context, lattice, path)
    assert report.met
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    contacts = stored_contacts(lattice.spacewarp)
    for foot in feet:
        after = _positions(bpy, foot, frames)
        mask = np.zeros(len(frames), dtype=bool)
        for c in contacts:
            if c.foot == foot:
                mask[c.start - 2 : c.end - 1] = True
        speed = np.linalg.norm(np.gradient(after, axis=0), axis=1)[mask].mean()
        own = np.linalg.norm(np.gradient(before[foot], axis=0), axis=1)[mask].mean()
        assert speed <= 1.1 * own, (foot, speed / own)  # the plants goal
