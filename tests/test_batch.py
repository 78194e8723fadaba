"""The batch command, run in its own processes as a pipeline would."""

import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import BATCH, KICK, PRESET, ROOT, WALK, batch, batch_module, reported_batch
from scenes import comparable_report, same_document

pytestmark = pytest.mark.blender

#: --plot needs matplotlib, an optional dependency of the batch command only.
HAVE_MATPLOTLIB = importlib.util.find_spec("matplotlib") is not None


def _hips_keys(bpy, path):
    """(data_path, index) -> keys of the warped armature's action in a saved file."""
    from spacewarp_addon.scene.blender.actions import channelbag, key_values

    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False)
    rig = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
    bag = channelbag(rig, create=False)
    return {(fc.data_path, fc.array_index): key_values(fc) for fc in bag.fcurves}


def test_help_documents_every_option():
    result = batch("--help")
    assert result.returncode == 0
    for option in (
        "--output",
        "--controls",
        "--lattice",
        "--preset",
        "--interpolation",
        "--frames",
        "--bake",
        "--location-tolerance",
        "--rotation-tolerance",
        "--report",
        "--plot",
        "--export-bvh",
        "--export-fbx",
        "--jobs",
        "--workers",
    ):
        assert option in result.stdout


def test_a_bvh_clip_with_a_preset(tmp_path, addon):
    import bpy

    out = tmp_path / "walk.blend"
    args = [WALK, "--preset", PRESET, "--frames", "2:120", "-o", out]
    report = reported_batch(tmp_path / "report.json", *args, "--export-bvh", tmp_path / "walk.bvh")
    assert report["settings"]["controls"] == ["cmu_12_03_walk:Hips"]
    assert report["settings"]["frames"] == [2, 120]
    control = report["controls"][0]
    assert control["name"] == "cmu_12_03_walk:Hips"
    assert {"keys_before", "keys_after", "fell_back", "max_location_error"} <= control.keys()
    # A mocap skeleton's motion is its F-curves': captured without stepping frames.
    assert report["captured"]["cmu_12_03_walk:Hips"] == "F-curves"
    assert set(report["timings"]) == {"load", "controls", "lattice", "bake", "write"}
    # Feet kept planted by default: the feet found, their contacts within the range.
    plants = report["plants"]
    assert plants["enabled"]
    feet = ["cmu_12_03_walk:LeftFoot", "cmu_12_03_walk:RightFoot"]
    assert sorted(plants["feet"]) == feet
    for foot in feet:
        assert plants["contacts"][foot]
        assert all(2 <= a <= b <= 120 for a, b in plants["contacts"][foot])
    assert (tmp_path / "walk.bvh").read_text().startswith("HIERARCHY")
    assert not list(tmp_path.glob(".spacewarp-*"))
    warped = _hips_keys(bpy, out)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(WALK))
    from spacewarp_addon.scene.blender.actions import channelbag, key_values

    source = {
        (fc.data_path, fc.array_index): key_values(fc)
        for fc in channelbag(bpy.context.active_object, create=False).fcurves
    }
    moved = warped[('pose.bones["Hips"].location', 0)][1:120, 1]
    assert np.abs(moved - source[('pose.bones["Hips"].location', 0)][1:120, 1]).max() > 0.5
    # Keys outside the range are the clip's own.
    np.testing.assert_array_equal(
        warped[('pose.bones["Hips"].location', 0)][200:],
        source[('pose.bones["Hips"].location', 0)][200:],
    )


@pytest.mark.skipif(not HAVE_MATPLOTLIB, reason="matplotlib is not installed (needed by --plot)")
def test_the_plot_is_a_picture(tmp_path):
    args = [WALK, "--preset", PRESET, "--frames", "2:60", "-o", tmp_path / "w.blend"]
    result = batch(*args, "--plot", tmp_path / "plot.png")
    assert result.returncode == 0, result.stderr[-3000:]
    assert (tmp_path / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "plot.png").stat().st_size > 20000  # two views, not an empty canvas


def test_blender_and_the_wheel_give_the_same_result(tmp_path, addon):
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(WALK), update_scene_duration=True)
    clip = tmp_path / "clip.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(clip))
    options = ["--preset", PRESET, "--frames", "2:100", "--bake", "all-frames"]
    wheel = batch(clip, *options, "-o", tmp_path / "a.blend", "--report", tmp_path / "a.json")
    assert wheel.returncode == 0, wheel.stderr[-3000:]
    as_blender = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tests" / "blender_jobs" / "as_blender.py"),
            str(clip),
            str(BATCH),
            *map(str, options),
            "-o",
            str(tmp_path / "b.blend"),
            "--report",
            str(tmp_path / "b.json"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert as_blender.returncode == 0, as_blender.stderr[-3000:]
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert same_document(comparable_report(a), comparable_report(b))
    keys_a, keys_b = _hips_keys(bpy, tmp_path / "a.blend"), _hips_keys(bpy, tmp_path / "b.blend")
    assert keys_a.keys() == keys_b.keys()
    for key in keys_a:
        np.testing.assert_array_equal(keys_a[key], keys_b[key])


def test_one_preset_gives_the_same_relative_warp_on_clips_of_any_size(tmp_path, addon):
    import bpy

    from scenes import chosen_samples

    from spacewarp_addon.kernel import deform
    from spacewarp_addon.kernel.lattice import Lattice
    from spacewarp_addon.kernel.preset import Preset
    from spacewarp_addon.scene.capture.samples import capture
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

    preset = Preset.from_json(PRESET.read_text())
    unit = preset.applied(
        Lattice.from_box(
            [0.5, 0.5, 0.5],
            [1, 1, 1],
            resolution=preset.resolution,
            interpolation=preset.interpolation,
        )
    )
    for clip, frames in ((WALK, "2:150"), (KICK, "1:201")):
        out = tmp_path / f"{clip.stem}.blend"
        # The preset's warp itself: feet planted would lower the hips where a leg
        # cannot reach (tests/test_plants.py).
        result = batch(
            clip, "--preset", PRESET, "--frames", frames, "--bake", "all-frames", "--plants",
            "off", "-o", out,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr[-3000:]
        bpy.ops.wm.open_mainfile(filepath=str(out), load_ui=False, use_scripts=False)
        lattice_ob = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
        samples = chosen_samples(lattice_ob)  # not the legs captured to follow them
        box = kernel_lattice(lattice_ob)
        rest = box.with_points(box.rest_points)

        def normalised(points, rest=rest):
            return rest.parameters(points) / (np.array(rest.resolution) - 1)

        source = samples.world_matrices()[..., :3, 3].reshape(-1, 3)
        warped = capture(bpy.context, samples.controls, samples.frames).world_matrices()
        expected = deform(unit, normalised(source))
        got = normalised(warped[..., :3, 3].reshape(-1, 3))
        np.testing.assert_allclose(got, expected, atol=1e-4)


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "no file"),
        ("control", "no object called 'Nobody'"),
        ("preset", "'interpolation': expected one of"),
        ("frames", "outside the clip"),
        ("folder", "does not exist"),
        ("overwrite", "never overwritten"),
        ("feet", "no bone of 'cmu_12_03_walk' matches 'Paw*'"),
        ("feet-armature", "expected ARMATURE:BONE_GLOB"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, case, message):
    out = tmp_path / "out.blend"
    args = [WALK, "--preset", PRESET, "-o", out]
    if case == "missing":
        args[0] = tmp_path / "nope.bvh"
    elif case == "control":
        args += ["--controls", "Nobody"]
    elif case == "preset":
        bad = json.loads(PRESET.read_text())
        bad["interpolation"] = "CUBIC"
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        args[2] = tmp_path / "bad.json"
    elif case == "frames":
        args += ["--frames", "900:1200"]  # the clip spans 1 to 566
    elif case == "folder":
        args[-1] = tmp_path / "missing" / "out.blend"
    elif case == "overwrite":
        args[-1] = WALK
    elif case == "feet":
        args += ["--feet", "cmu_12_03_walk:Paw*"]
    elif case == "feet-armature":
        args += ["--feet", "Nobody:LeftFoot"]
    result = batch(*args)
    assert result.returncode == 2, result.stderr[-2000:]
    assert message in result.stderr
    assert not out.exists() and not list(tmp_path.glob("**/*.blend"))


@pytest.mark.parametrize(
    "field", ["version", "resolution", "interpolation", "padding", "orientation", "offsets"]
)
def test_each_missing_preset_field_is_bad_input(tmp_path, field):
    spacewarp_batch = batch_module()

    data = json.loads(PRESET.read_text())
    del data[field]
    (tmp_path / "p.json").write_text(json.dumps(data))
    args = spacewarp_batch.parser().parse_args(
        [str(WALK), "--preset", str(tmp_path / "p.json"), "-o", str(tmp_path / "o.blend")]
    )
    with pytest.raises(spacewarp_batch.BadInput, match=f"'{field}': missing"):
        spacewarp_batch.validate(args, blender=False)


def test_scripts_of_a_blend_from_elsewhere_never_run(tmp_path, addon):
    import bpy

    marker_text, marker_driver = tmp_path / "text_ran", tmp_path / "driver_ran"
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(WALK), update_scene_duration=True)
    text = bpy.data.texts.new("on_load.py")
    text.write(f"import pathlib\npathlib.Path({str(marker_text)!r}).touch()\n")
    text.use_module = True  # registered: runs when the file loads with scripts allowed
    empty = bpy.data.objects.new("Trap", None)
    bpy.context.scene.collection.objects.link(empty)
    driver = empty.driver_add("location", 0).driver
    driver.expression = f"__import__('pathlib').Path({str(marker_driver)!r}).touch() or 1.0"
    clip = tmp_path / "trap.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(clip))
    result = batch(clip, "--preset", PRESET, "--frames", "2:40", "-o", tmp_path / "out.blend")
    assert result.returncode == 0, result.stderr[-3000:]
    assert not marker_text.exists()
    assert not marker_driver.exists()


def test_jobs_in_parallel_give_the_files_of_the_jobs_one_by_one(tmp_path, addon):
    import bpy

    jobs = []
    for i, (clip, frames) in enumerate(
        ((WALK, "2:80"), (WALK, "100:160"), (KICK, "1:90"), (KICK, "50:150"))
    ):
        jobs.append(
            {
                "input": str(clip),
                "preset": str(PRESET),
                "frames": frames,
                "bake": "all-frames",
                "output": str(tmp_path / f"parallel{i}.blend"),
                "report": str(tmp_path / f"parallel{i}.json"),
            }
        )
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    result = batch("--jobs", tmp_path / "jobs.json", "--workers", 2)
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    for i, job in enumerate(jobs):
        args = [job["input"], "--preset", job["preset"], "--frames", job["frames"]]
        args += ["--bake", "all-frames", "-o", tmp_path / f"single{i}.blend"]
        b = reported_batch(tmp_path / f"single{i}.json", *args)
        a = json.loads((tmp_path / f"parallel{i}.json").read_text())
        assert same_document(comparable_report(a), comparable_report(b))
        keys_a = _hips_keys(bpy, tmp_path / f"parallel{i}.blend")
        keys_b = _hips_keys(bpy, tmp_path / f"single{i}.blend")
        for key in keys_a:
            np.testing.assert_array_equal(keys_a[key], keys_b[key])
    printed = batch("--jobs", tmp_path / "jobs.json", "--print-jobs")
    assert printed.returncode == 0 and printed.stdout.count("spacewarp_batch.py") == 4


def test_an_fbx_clip(tmp_path, addon):
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(KICK), update_scene_duration=True)
    clip = tmp_path / "kick.fbx"
    assert bpy.ops.export_scene.fbx(filepath=str(clip), bake_anim=True) == {"FINISHED"}
    args = [clip, "--preset", PRESET, "--frames", "2:60", "-o", tmp_path / "kick.blend"]
    report = reported_batch(tmp_path / "kick.json", *args)
    assert report["controls"] and report["controls"][0]["keys_after"] > 0


def test_a_plain_lattice_bone_collections_and_exports(tmp_path, addon):
    import bpy

    from scenes import chain_armature

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.frame_end = 40
    rig = chain_armature(bpy, "Rig", np.random.default_rng(90))
    collection = rig.data.collections.new("Controls")
    for name in ("bone1", "bone2"):
        collection.assign(rig.data.bones[name])
    cage = bpy.data.objects.new("Cage", bpy.data.lattices.new("Cage"))
    bpy.context.scene.collection.objects.link(cage)
    cage.scale = (6, 6, 6)
    cage.data.points_u = cage.data.points_v = cage.data.points_w = 3
    rng = np.random.default_rng(91)
    for point in cage.data.points:
        point.co_deform = np.array(point.co) + rng.uniform(-0.05, 0.05, 3)
    clip = tmp_path / "rig.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(clip))
    args = [clip, "--controls", "Rig:@Controls", "--lattice", "Cage", "--bake", "all-frames"]
    args += ["-o", tmp_path / "out.blend", "--export-fbx", tmp_path / "out.fbx"]
    report = reported_batch(tmp_path / "r.json", *args)
    assert report["settings"]["controls"] == ["Rig:bone1", "Rig:bone2"]
    assert report["settings"]["lattice"] == "Cage"
    assert report["settings"]["interpolation"] == "BSPLINE"  # the lattice's own type
    assert (tmp_path / "out.fbx").stat().st_size > 1000
    unknown = batch(
        clip, "--controls", "Rig:@Nope", "--lattice", "Cage", "-o", tmp_path / "x.blend"
    )
    assert unknown.returncode == 2 and "no bone collection 'Nope'" in unknown.stderr


def test_feet_planted_by_default_and_left_alone_with_plants_off(tmp_path, addon):
    import bpy

    runs = {}
    for plants in ("on", "off"):
        out = tmp_path / f"{plants}.blend"
        args = [WALK, "--preset", PRESET, "--frames", "2:120", "--bake", "all-frames"]
        args += ["--plants", plants, "--feet", "cmu_12_03_walk:*Foot", "-o", out]
        report = reported_batch(tmp_path / f"{plants}.json", *args)
        runs[plants] = (_hips_keys(bpy, out), report["plants"])
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(WALK))
    from spacewarp_addon.scene.blender.actions import channelbag, key_values

    source = {
        (fc.data_path, fc.array_index): key_values(fc)
        for fc in channelbag(bpy.context.active_object, create=False).fcurves
    }
    thigh = ('pose.bones["LeftUpLeg"].rotation_euler', 0)
    off, on = runs["off"][0][thigh], runs["on"][0][thigh]
    np.testing.assert_array_equal(off, source[thigh])  # off: the legs as they were
    assert np.abs(on[1:120, 1] - source[thigh][1:120, 1]).max() > 1e-3  # on: solved
    assert not runs["off"][1]["enabled"] and runs["on"][1]["enabled"]
