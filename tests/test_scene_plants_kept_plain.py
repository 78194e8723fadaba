"""Feet kept planted never worse than off, judged on the baked result: a
contact left on the plain warp ends as plants off leaves it, though the root is
lowered for the other foot (the boxing clip under the curve walk, in real Blender)."""

import json

import numpy as np
import pytest
from conftest import PRESET, ROOT, batch, batch_module

pytestmark = pytest.mark.blender

BOXING = ROOT / "tests" / "data" / "boxing_toes_1_600.bvh"


def _feet(bpy, blend, feet):
    """Label -> (F, 3) world ankle heads of the baked file, and the first frame."""
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    rigs = {label: bpy.data.objects[label.rsplit(":", 1)[0]] for label in feet}
    out = {label: [] for label in feet}
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
        for label, rig in rigs.items():
            head = rig.matrix_world @ rig.pose.bones[label.rsplit(":", 1)[1]].head
            out[label].append(tuple(head))
    return {label: np.array(p) for label, p in out.items()}, scene.frame_start


def _path(positions):
    return float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())


def test_a_contact_kept_on_the_plain_warp_ends_as_plants_off_leaves_it(empty_scene, tmp_path):
    import bpy

    from spacewarp_addon.scene.feet.plants import plant_setup_of

    reports, feet = {}, {}
    for plants in ("on", "off"):
        blend, report = tmp_path / f"{plants}.blend", tmp_path / f"{plants}.json"
        result = batch(
            BOXING, "-o", blend, "--preset", PRESET, "--report", report, "--plants", plants
        )
        assert result.returncode == 0, result.stderr[-3000:]
        reports[plants] = json.loads(report.read_text())["plants"]
        if plants == "on":
            lines = result.stdout.splitlines()
        feet[plants], first = _feet(bpy, blend, reports["on"]["feet"])
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    setup = plant_setup_of(lattice)
    plants = reports["on"]
    kept = {(label, a, b) for label, spans in plants["kept_plain"].items() for a, b, _ in spans}
    assert kept, plants["kept_plain"]  # the clip leaves contacts on the plain warp
    assert plants["lowered_frames"]  # and lowers the root for the others
    height = max(setup.heights.values())
    for label, contacts in plants["contacts"].items():
        leg = next(leg for leg in setup.legs if leg.label == label)
        blend = setup.thresholds(label, leg.armature).blend
        on, off = feet["on"][label], feet["off"][label]
        for a, b in contacts:
            i, j = a - first, b - first
            if (label, a, b) in kept:  # as off, though the root is lowered there
                np.testing.assert_allclose(on[i : j + 1], off[i : j + 1], atol=1e-6 * height)
                continue
            # Held: never worse than off, the blend frames around the contact too.
            window = slice(max(0, i - blend), min(len(on), j + blend + 1))
            assert _path(on[window]) <= _path(off[window]) + 1e-6 * height, (label, a, b)

    # The console names the contacts found, those held and those kept plain.
    feet_line = next(line for line in lines if "feet planted:" in line)
    for label, contacts in plants["contacts"].items():
        found, plain = len(contacts), len(plants["kept_plain"].get(label, []))
        text = (
            f"{label.rsplit(':', 1)[1]} ({found} contact{'s' * (found != 1)}, {found - plain} held"
        )
        assert text + (f", {plain} kept on the plain warp)" if plain else ")") in feet_line
    assert "6 leg bones that keep the feet planted" in next(l for l in lines if " baked " in l)


def test_the_summary_says_no_contact_was_held_when_none_was(empty_scene, tmp_path):
    """The lines of a bake that planted the legs yet held no contact (every one
    kept on the plain warp): the leg bones are not said to keep feet planted."""
    from types import SimpleNamespace

    import bpy

    from spacewarp_addon.scene.feet.plants import PlantReport, plant_setup_of

    spacewarp_batch = batch_module()

    blend = tmp_path / "k.blend"
    result = batch(BOXING, "-o", blend, "--preset", PRESET, "--frames", "1:40")
    assert result.returncode == 0, result.stderr[-3000:]
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    left, right = "boxing_toes_1_600:LeftAnkle", "boxing_toes_1_600:RightAnkle"
    baked = ["boxing_toes_1_600:Hips", *plant_setup_of(lattice).added]
    report = SimpleNamespace(
        controls=[SimpleNamespace(label=label, channels_written=3) for label in baked],
        plants=PlantReport(
            contacts={left: 0, right: 0}, kept_plain={left: [[1, 30, "out of reach"]]}
        ),
        length=lambda value: f"{value:.3g} m",
        curve_position_error=0.0,
        curve_rotation_error=0.0,
    )
    line = spacewarp_batch.summary_line(lattice, report, [None], (1, 40), [])
    assert "baked 7 (1 control and 6 leg bones, no foot contact held)" in line, line
    feet_line = spacewarp_batch._feet_line(lattice, report)
    assert "LeftAnkle (1 contact, 0 held, 1 kept on the plain warp)" in feet_line, feet_line
    assert "RightAnkle (0 contacts, 0 held)" in feet_line, feet_line
