"""Paths that reach, in real Blender: a walk laid along a quarter turn, an
S-curve and a half turn through the operator and the batch (with nothing but
the curve given), pins alone through the batch, a miss that exits non-zero
with nothing written, the pin and contact operators from the rig, and a
bevelled curve followed along its centre line."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import WALK

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parent.parent
HIPS = "cmu_12_03_walk:Hips"
#: Frames of each case: the quarter turn and the S-curve take the walk's first
#: 200 frames along a path of their length, the half turn 400 frames (about
#: twice the length) along a half circle of their length.
CASES = {"quarter turn": (2, 201), "S-curve": (2, 201), "half turn": (2, 401)}
TURNS = {"quarter turn": 90.0, "S-curve": 0.0, "half turn": 180.0}


def _positions(bpy, label, frames):
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture

    return capture(bpy.context, [ControlRef.parse(label)], frames).world_matrices()[:, 0]


def _arc(start, forward, length, angle, sign=1.0, points=40):
    """(points, 3) an arc turning ``angle`` radians left (``sign`` 1) or right."""
    side = np.cross([0.0, 0.0, 1.0], forward) * sign
    radius = length / angle
    a = np.linspace(0.0, angle, points)
    return start + radius * (np.sin(a)[:, None] * forward + (1 - np.cos(a))[:, None] * side)


def _path(kind: str, source: np.ndarray) -> np.ndarray:
    """The case's path from the walk's start (on the ground), as long as the
    walk travels."""
    travel = source[-1, :2, 3] - source[0, :2, 3]
    length = np.linalg.norm(travel)
    forward = np.array([*(travel / length), 0.0])
    start = source[0, :3, 3] * [1.0, 1.0, 0.0]
    if kind == "quarter turn":
        return _arc(start, forward, length, np.pi / 2)
    if kind == "half turn":
        return _arc(start, forward, length, np.pi)
    first = _arc(start, forward, length / 2, np.pi / 3)
    heading = (first[-1] - first[-2]) / np.linalg.norm(first[-1] - first[-2])
    return np.concatenate([first, _arc(first[-1], heading, length / 2, np.pi / 3, -1.0)[1:]])


def _curve_object(bpy, name: str, path: np.ndarray, bevel: float = 0.0):
    curve = bpy.data.curves.new(name, "CURVE")
    curve.dimensions = "3D"
    curve.bevel_depth = bevel
    spline = curve.splines.new("POLY")
    spline.points.add(len(path) - 1)
    for point, co in zip(spline.points, path, strict=True):
        point.co = (*co, 1.0)
    ob = bpy.data.objects.new(name, curve)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _load_walk(bpy, kind):
    """The walk over the case's frames, its source root (F, 4, 4) and path."""
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(WALK), update_scene_fps=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = CASES[kind]
    source = _positions(bpy, HIPS, range(CASES[kind][0], CASES[kind][1] + 1))
    return source, _path(kind, source)


def _distance_to(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(F,) horizontal distance of points (F, 3) from a polyline (N, 3)."""
    a, b = path[:-1, None, :2], path[1:, None, :2]
    p = points[None, :, :2]
    ab = b - a
    t = np.clip(np.einsum("sfi,sfi->sf", p - a, ab) / np.einsum("sfi,sfi->sf", ab, ab), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=2).min(axis=0)


def _assert_follows(kind: str, source: np.ndarray, baked: np.ndarray, path: np.ndarray):
    """The goals: the root on the path (beyond its own sway) within 5% of the
    path's length on average, its end within 10%, its heading turned as the
    path's within 20 degrees."""
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    travel = source[-1, :2, 3] - source[0, :2, 3]
    forward = travel / np.linalg.norm(travel)
    sway = np.abs((source[:, :2, 3] - source[0, :2, 3]) @ [-forward[1], forward[0]])
    off = np.maximum(_distance_to(baked[:, :3, 3], path) - sway, 0.0).mean()
    assert off <= 0.05 * length, (kind, off / length)
    end = np.linalg.norm(baked[-1, :2, 3] - path[-1, :2])
    assert end <= 0.10 * length, (kind, end / length)
    axis = int(np.argmax(np.abs(source[0, :2, :3].T @ forward)))  # the root's axis along travel
    yaw = [np.arctan2(m[1, axis], m[0, axis]) for m in (source[-1], baked[-1])]
    turned = np.degrees(yaw[1] - yaw[0]) % 360.0
    turned = turned - 360.0 if turned > 270.0 else turned
    assert abs(turned - TURNS[kind]) <= 20.0, (kind, turned)


@pytest.mark.parametrize("kind", list(CASES))
def test_a_walk_follows_a_path_through_the_operator(empty_scene, kind):
    import bpy

    from spacewarp_addon.kernel import deform
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, warp_options
    from spacewarp_addon.scene.lattice.pins import Pin, solve_lattice, store_pins, stored_pins

    source, path = _load_walk(bpy, kind)
    _curve_object(bpy, "Path", path)
    first, last = CASES[kind]
    # Build as a new user does: the default 4 x 4 x 4 lattice around the root.
    assert bpy.ops.spacewarp.build_lattice(controls=HIPS, plants=False) == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    assert bpy.ops.spacewarp.follow_path(lattice=lattice.name, curve="Path") == {"FINISHED"}
    # Re-laid along the travel, with as many points along it as the turning needs.
    data = lattice.data
    assert data.points_v > 4 and (data.points_u, data.points_w) == (4, 4)
    assert data.points_v >= {"quarter turn": 13, "S-curve": 17, "half turn": 25}[kind]
    # A pin on top of the path: the hips a little higher at frame 100, solved
    # as a small correction with the path's pins.
    bent = kernel_lattice(lattice, **warp_options(lattice.spacewarp))
    raised = deform(bent, source[98:99, :3, 3])[0] + [0.0, 0.0, 0.002 * bent.diagonal]
    store_pins(lattice.spacewarp, [*stored_pins(lattice.spacewarp), Pin(HIPS, 100, raised)])
    report = solve_lattice(bpy.context, lattice)
    assert report.met and not report.keyed_frames and not report.folded, report.summary()
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    baked = _positions(bpy, HIPS, range(first, last + 1))
    _assert_follows(kind, source, baked, path)
    tolerance = 0.01 * kernel_lattice(lattice).diagonal
    for pin in stored_pins(lattice.spacewarp):
        assert pin.path or pin.frame == 100
        assert np.linalg.norm(baked[pin.frame - first, :3, 3] - pin.target) < tolerance
    np.testing.assert_allclose(baked[98, :3, 3], raised, atol=1e-4)


def _saved_walk_with_path(bpy, tmp_path, kind) -> Path:
    source, path = _load_walk(bpy, kind)
    _curve_object(bpy, "Path", path)
    blend = tmp_path / f"walk_{kind.replace(' ', '_')}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend, source, path


@pytest.mark.parametrize("kind", list(CASES))
def test_the_batch_follows_a_curve_with_nothing_else_given(addon, tmp_path, kind):
    import bpy

    from conftest import batch

    blend, source, path = _saved_walk_with_path(bpy, tmp_path, kind)
    first, last = CASES[kind]
    out, report = tmp_path / "out.blend", tmp_path / "out.json"
    result = batch(blend, "--follow", "Path", "--frames", f"{first}:{last}", "--plants", "off",
                   "--bake", "all-frames", "-o", out, "--report", report)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    document = json.loads(report.read_text())
    assert document["pins"]["pins"] and not document["pins"]["missed"]
    bpy.ops.wm.open_mainfile(filepath=str(out), load_ui=False)
    baked = _positions(bpy, HIPS, range(first, last + 1))
    _assert_follows(kind, source, baked, path)


def test_the_batch_pins_with_nothing_else_given_and_a_miss_writes_nothing(addon, tmp_path):
    import bpy

    from conftest import batch

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(WALK))
    source = _positions(bpy, HIPS, range(2, 121))[:, :3, 3]
    target = source[58] + [0.3, 0.2, 0.0]
    spec = f"{HIPS}@60={target[0]},{target[1]},{target[2]}"
    common = ["--frames", "2:120", "--plants", "off", "--bake", "all-frames"]
    out, report = tmp_path / "pinned.blend", tmp_path / "pinned.json"
    result = batch(WALK, *common, "--pin", spec, "-o", out, "--report", report)
    assert result.returncode == 0, result.stderr[-3000:]
    (pin,) = json.loads(report.read_text())["pins"]["pins"]
    assert pin["met"] and pin["residual"] < 1e-4
    bpy.ops.wm.open_mainfile(filepath=str(out), load_ui=False)
    assert np.linalg.norm(_positions(bpy, HIPS, [60])[0, :3, 3] - target) < 1e-4
    # One point asked to go two places at one frame: missed by half the gap each.
    other = target + [0.0, 2.0, 0.0]
    apart = ["--pin", spec, "--pin", f"{HIPS}@60={other[0]},{other[1]},{other[2]}"]
    missed = tmp_path / "missed.blend"
    result = batch(WALK, *common, *apart, "-o", missed, "--report", tmp_path / "missed.json")
    assert result.returncode == 4, result.stderr[-3000:]
    assert f"pin {HIPS}@60 missed by 1 units" in result.stderr
    assert "would help" in result.stderr
    assert not missed.exists() and not (tmp_path / "missed.json").exists()
    assert not list(tmp_path.glob(".spacewarp-*"))
    # --allow-miss writes it, saying what was missed.
    result = batch(WALK, *common, *apart, "--allow-miss", "-o", missed)
    assert result.returncode == 0 and missed.exists(), result.stderr[-3000:]
    assert "warning: pin" in result.stderr
    # A larger tolerance counts it met.
    result = batch(WALK, *common, *apart, "--pin-tolerance", "1.5", "-o", tmp_path / "t.blend")
    assert result.returncode == 0, result.stderr[-3000:]
    result = batch(WALK, *common, "--pin", spec, "--pin-tolerance", "-1", "-o", out)
    assert result.returncode == 2 and "--pin-tolerance" in result.stderr


def test_pin_and_contact_operators_work_from_the_rig(empty_scene):
    import bpy

    from spacewarp_addon.scene.feet.plants import stored_contacts

    bpy.ops.import_anim.bvh(filepath=str(WALK))
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 2, 121
    assert bpy.ops.spacewarp.build_lattice(controls=HIPS) == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="POSE")
    rig.data.bones.active = rig.data.bones["Hips"]
    bpy.context.scene.frame_set(30)
    assert bpy.ops.spacewarp.add_pin() == {"FINISHED"}
    assert len(lattice.spacewarp.pins) == 1
    assert bpy.ops.spacewarp.remove_pin.poll()
    assert bpy.ops.spacewarp.remove_pin() == {"FINISHED"}
    assert not len(lattice.spacewarp.pins)
    assert not bpy.ops.spacewarp.remove_pin.poll()  # nothing left to remove
    contacts = len(stored_contacts(lattice.spacewarp))
    assert contacts and bpy.ops.spacewarp.remove_contact() == {"FINISHED"}
    assert len(stored_contacts(lattice.spacewarp)) == contacts - 1
    assert bpy.ops.spacewarp.detect_contacts() == {"FINISHED"}
    assert len(stored_contacts(lattice.spacewarp)) == contacts
    foot = stored_contacts(lattice.spacewarp)[0].foot
    assert bpy.ops.spacewarp.add_contact(foot=foot, start=40, end=50) == {"FINISHED"}
    assert len(stored_contacts(lattice.spacewarp)) == contacts + 1
    bpy.ops.object.mode_set(mode="OBJECT")


def test_a_bevelled_curve_is_followed_along_its_centre_line(empty_scene):
    import bpy

    from spacewarp_addon.scene.lattice.paths import curve_points

    path = _arc(np.zeros(3), np.array([1.0, 0.0, 0.0]), 61.6, np.pi / 2)
    tube = _curve_object(bpy, "Tube", path, bevel=2.0)
    tube.data.extrude = 0.5
    tube.location = (1.0, 2.0, 0.0)
    points = curve_points(tube)
    length = np.linalg.norm(np.diff(points, axis=0), axis=1).sum()
    np.testing.assert_allclose(length, 61.6, rtol=1e-3)  # the tube's surface: about 385
    np.testing.assert_allclose(points[[0, -1]], path[[0, -1]] + [1.0, 2.0, 0.0], atol=1e-4)
    # The curve itself is as it was (evaluated from a copy).
    assert tube.data.bevel_depth == 2.0 and tube.data.extrude == 0.5
    assert not [ob for ob in bpy.data.objects if ob.name.startswith(".")]


def test_check_lattice_finds_no_fold_where_the_solve_says_none(empty_scene, capfd):
    import bpy

    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice
    from spacewarp_addon.scene.lattice.pins import solve_lattice

    bpy.ops.import_anim.bvh(filepath=str(WALK))
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 2, 121
    assert bpy.ops.spacewarp.build_lattice(controls=HIPS, plants=False) == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    source = _positions(bpy, HIPS, range(2, 122))[:, :3, 3]
    bpy.context.view_layer.objects.active = lattice
    size = float(kernel_lattice(lattice).box_size.max())
    for frame, shift in ((20, (0.4, 0.0, 0.0)), (60, (-0.4, 0.3, 0.0)), (100, (0.5, -0.4, 0.1))):
        bpy.context.scene.frame_set(frame)
        bpy.context.scene.cursor.location = source[frame - 2] + np.array(shift) * size
        assert bpy.ops.spacewarp.add_pin(control=HIPS, to_cursor=True) == {"FINISHED"}
    report = solve_lattice(bpy.context, lattice, still=True)
    assert report.damping < 1.0 and not report.folded and report.folded_cells == 0
    capfd.readouterr()
    assert bpy.ops.spacewarp.check_lattice() == {"FINISHED"}
    said = capfd.readouterr().out
    assert "cells stretched" in said and " 0 folded" in said, said


def test_check_lattice_reads_the_lattice_as_the_warp_does(empty_scene, capfd):
    """A Bezier Spacewarp lattice (its Blender data B-spline, which Blender's own
    modifier would use) whose inner points moved two thirds of the box: the
    warp (Bernstein) folds nowhere, the B-spline would fold a cell; Check
    Lattice says what the solve's guard and the bake see."""
    import bpy

    from scenes import keyed_empty

    from spacewarp_addon.kernel import cell_stretch
    from spacewarp_addon.scene.lattice.lattice_object import (
        kernel_lattice,
        warp_options,
        write_points,
    )

    keyed_empty(bpy, "Prop", [(1, (0, 0, 0), (0, 0, 0)), (20, (3, 3, 3), (0, 0, 0))])
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 20
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    lattice = [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]
    assert lattice.spacewarp.interpolation == "BEZIER"
    assert lattice.data.interpolation_type_u == "KEY_BSPLINE"
    warp = kernel_lattice(lattice, **warp_options(lattice.spacewarp))
    moved = np.zeros(warp.points.shape)
    moved[1, 1:3, 1:3] = warp.matrix_world[:3, 0] * (2.0 / 3.0) * warp.box_extent_local[0]
    write_points(lattice, warp.with_points(warp.points + moved))
    warp = kernel_lattice(lattice, **warp_options(lattice.spacewarp))
    assert not cell_stretch(warp).folded.any()
    assert cell_stretch(kernel_lattice(lattice)).folded.any()  # as the B-spline data reads
    bpy.context.view_layer.objects.active = lattice
    capfd.readouterr()
    assert bpy.ops.spacewarp.check_lattice() == {"FINISHED"}
    said = capfd.readouterr().out
    assert "cells stretched" in said and " 0 folded" in said, said


def _trimmed_hips(bpy, tmp_path, frames):
    """The walk trimmed to ``frames`` frames, and its hips' positions (F, 3)."""
    from conftest import trimmed_walk

    clip = trimmed_walk(tmp_path, frames=frames, name="cmu_12_03_walk.bvh")
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(clip))
    return clip, _positions(bpy, HIPS, range(1, frames + 1))[:, :3, 3]


def test_a_path_shorter_than_the_travel_is_a_miss_said_in_units(addon, tmp_path):
    import bpy

    from conftest import batch

    clip, hips = _trimmed_hips(bpy, tmp_path, 60)
    travel = hips[-1] - hips[0]
    travel[2] = 0.0
    points = tmp_path / "short.json"  # straight on, half as long as the travel
    points.write_text(json.dumps([hips[0].tolist(), (hips[0] + travel / 2).tolist()]))
    out, report = tmp_path / "short.blend", tmp_path / "short.json.report"
    common = [clip, "--follow-points", points, "--plants", "off", "-o", out, "--report", report]
    result = batch(*common)
    assert result.returncode == 4, result.stderr[-3000:]
    assert "shorter than the motion's travel" in result.stderr
    assert "a longer path or fewer frames would help" in result.stderr
    assert not out.exists() and not report.exists()
    result = batch(*common, "--allow-miss")
    assert result.returncode == 0, result.stderr[-3000:]
    summary = next(x for x in result.stdout.splitlines() if "captured" in x)
    assert "path too short" in summary and " units past its end" in summary
    assert " m;" not in summary and " mm;" not in summary and " units, " in summary
    document = json.loads(report.read_text())
    assert document["units"]["length"] == "the BVH file's units (Blender units)"
    (miss,) = [w for w in document["warnings"] if w["kind"] == "pin missed"]
    half = float(np.linalg.norm(travel)) / 2
    assert miss["distance"] == pytest.approx(half, rel=0.05)
    assert miss["frames"][-1] == 60 and len(miss["frames"]) < 40


def test_a_tight_turn_narrows_in_words_and_warns_when_the_feet_would_cross(addon, tmp_path):
    import bpy

    from conftest import batch

    clip, hips = _trimmed_hips(bpy, tmp_path, 40)
    forward = hips[-1] - hips[0]
    forward[2] = 0.0
    length = float(np.linalg.norm(forward))
    forward /= length
    side = np.cross([0.0, 0.0, 1.0], forward)
    radius = 0.02 * length  # a hairpin far tighter than the walk is wide
    a = np.linspace(0.0, np.pi, 12)[1:-1]
    turn = (
        hips[0]
        + 0.4 * length * forward
        + radius * (np.sin(a)[:, None] * forward + (1 - np.cos(a))[:, None] * side)
    )
    back = hips[0] + 2 * radius * side - 0.4 * length * forward
    path = [hips[0], hips[0] + 0.4 * length * forward, *turn, back]
    points = tmp_path / "hairpin.json"
    points.write_text(json.dumps([np.asarray(p).tolist() for p in path]))
    out, report = tmp_path / "hairpin.blend", tmp_path / "hairpin.report.json"
    args = [clip, "--follow-points", points, "--plants", "off", "--allow-miss", "-o", out]
    result = batch(*args, "--report", report, "--strict")
    assert result.returncode == 3, result.stderr[-3000:]
    summary = next(x for x in result.stdout.splitlines() if "captured" in x)
    assert "across the travel where the path turns tighter than the lattice is wide" in summary
    assert "the feet may cross" in summary
    document = json.loads(report.read_text())
    assert document["pins"]["narrowing"] < 0.5
    assert "narrowed to" in document["pins"]["narrowing_note"]
    assert [w for w in document["warnings"] if w["kind"] == "narrowed"]


def test_follow_names_what_it_was_given_and_the_curves_there_are(addon, tmp_path):
    import bpy

    from conftest import batch, one_line_bad_input

    clip, hips = _trimmed_hips(bpy, tmp_path, 20)
    result = batch(clip, "--follow", "Nope", "-o", tmp_path / "x.blend")
    line = one_line_bad_input(result)
    assert "no object 'Nope'" in line and "the file has no curve objects" in line
    result = batch(clip, "--follow", "cmu_12_03_walk", "-o", tmp_path / "x.blend")
    assert "'cmu_12_03_walk' is an armature, not a curve" in one_line_bad_input(result)
    for name in ("Road", "Lane"):
        _curve_object(bpy, name, hips[[0, -1]])
    blend = tmp_path / "curves.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    line = one_line_bad_input(batch(blend, "--follow", "Nope", "-o", tmp_path / "x.blend"))
    assert "no object 'Nope'; the file's curve objects: 'Lane', 'Road'" in line


def test_allow_miss_lists_each_pin_missed_among_the_warnings(addon, tmp_path):
    import bpy

    from conftest import batch

    clip, hips = _trimmed_hips(bpy, tmp_path, 20)
    target = hips[9] + [0.3, 0.2, 0.0]
    other = target + [0.0, 2.0, 0.0]
    apart = [f"--pin={HIPS}@10={p[0]},{p[1]},{p[2]}" for p in (target, other)]
    report = tmp_path / "missed.json"
    result = batch(clip, *apart, "--plants", "off", "--allow-miss", "-o", tmp_path / "m.blend",
                   "--report", report)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    summary = next(x for x in result.stdout.splitlines() if "captured" in x)
    assert "2 of 2 pins missed (by 1 units)" in summary
    missed = [w for w in json.loads(report.read_text())["warnings"] if w["kind"] == "pin missed"]
    assert [(w["control"], w["frame"]) for w in missed] == [(HIPS, 10), (HIPS, 10)]
    assert [w["distance"] for w in missed] == pytest.approx([1.0, 1.0], abs=1e-3)
