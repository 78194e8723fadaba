"""The batch command's inputs and what it tells: side files checked before they
are read, numbers and frame times in range, repeatable job options, messages
that show user values safely, and a summary line that names what the report
found (``--strict`` makes that exit 3). Every run is a real subprocess."""

import importlib.util
import json
import os
import re
import signal

import pytest
from conftest import KICK, PRESET, ROOT, WALK, batch, batch_module, one_line_bad_input, trimmed_walk
from scenes import armature_in_edit_mode

pytestmark = pytest.mark.blender

HAVE_MATPLOTLIB = importlib.util.find_spec("matplotlib") is not None
HUGE = "1" + "0" * 400  # an integer literal no float holds


def _summary(result) -> str:
    return next(x for x in result.stdout.splitlines() if x.startswith("spacewarp_batch: captured"))


def _preset_text(tmp_path, old, new, name="p.json"):
    text = json.dumps(json.loads(PRESET.read_text()))
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


def _preset_with(tmp_path, name="p.json", **fields):
    data = json.loads(PRESET.read_text()) | fields
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


# -- what the run tells --------------------------------------------------------------------


def test_the_summary_line_names_what_the_report_found_and_strict_exits_3(tmp_path):
    args = [KICK, "--preset", PRESET, "-o", tmp_path / "k.blend", "--report", tmp_path / "k.json"]
    result = batch(*args)
    assert result.returncode == 0, result.stderr[-2000:]
    line = _summary(result)
    assert "largest curve error" in line
    for phrase in (
        "stretch on 198 of 201 frames",
        "shrink on 198 of 201 frames",
        "root lowered by up to 6.41 units",
    ):
        assert phrase in line, line
    assert re.search(r"a foot out of reach on [1-9]\d* frames", line), line
    report = json.loads((tmp_path / "k.json").read_text())
    assert report["units"]["length"] == "the BVH file's units (Blender units)"
    assert report["baked"]["controls"] == ["cmu_10_01_soccer_kick:Hips"]
    assert len(report["baked"]["leg_bones_for_planted_feet"]) == 6
    lowering = report["plants"]["max_lowering"]
    assert round(lowering["cmu_10_01_soccer_kick:Hips"], 1) == 6.4
    # Named: the control warped and the leg bones baked to keep the feet planted.
    assert "baked 7 (1 control and 6 leg bones" in line
    strict = batch(*args[:-4], "-o", tmp_path / "s.blend", "--strict")
    assert strict.returncode == 3, strict.stderr[-2000:]
    assert "stretch on 198 of 201 frames" in _summary(strict)
    assert (tmp_path / "s.blend").exists()  # written, for a look: exit 3 tells


def test_strict_exits_0_when_the_report_found_nothing(tmp_path):
    still = json.loads(PRESET.read_text())
    still["offsets"] = (0.0 * __import__("numpy").array(still["offsets"])).tolist()
    preset = tmp_path / "still.json"
    preset.write_text(json.dumps(still))
    result = batch(
        trimmed_walk(tmp_path), "--preset", preset, "--plants", "off", "-o", tmp_path / "o.blend",
        "--strict",
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr[-2000:]
    assert "warning" not in _summary(result)
    assert "nothing changed" in _summary(result)  # and why, where the bake says


def test_pins_missed_are_named_and_strict_exits_3(tmp_path):
    pins = ["--pin", "walk:Hips@5=0,0,1", "--pin", "walk:Hips@5=3,3,3"]  # one frame, two places
    result = batch(
        trimmed_walk(tmp_path), "--preset", PRESET, *pins, "--still-lattice",
        "-o", tmp_path / "o.blend", "--strict", "--allow-miss",
    )  # fmt: skip
    assert result.returncode == 3, result.stderr[-2000:]
    assert "2 of 2 pins missed" in _summary(result)


def test_help_and_readme_document_strict_and_exit_3():
    text = batch("--help").stdout
    assert "--strict" in text
    assert re.search(r"^  3 ", text, re.M), text
    readme = (ROOT / "README.md").read_text()
    assert "--strict" in readme and "exit 3" in readme


def test_reports_never_hold_a_bare_nan():
    spacewarp_batch = batch_module()

    assert json.loads(spacewarp_batch.report_json({"error": 0.5}))["error"] == 0.5
    with pytest.raises(ValueError):
        spacewarp_batch.report_json({"error": float("nan")})


# -- side inputs: regular files of a sane size ----------------------------------------------


@pytest.mark.parametrize(
    ("option", "case"),
    [
        ("--preset", "fifo"),
        ("--preset", "/dev/zero"),
        ("--follow-points", "/dev/zero"),
        ("--jobs", "/dev/zero"),
        ("--jobs", "fifo"),
        ("--preset", "huge"),
        ("--preset", "folder"),
    ],
)
def test_side_inputs_must_be_regular_files_of_a_sane_size(tmp_path, option, case):
    if case == "fifo":
        path = tmp_path / "fifo.json"
        os.mkfifo(path)
    elif case == "huge":
        path = tmp_path / "huge.json"
        with open(path, "wb") as handle:
            handle.truncate(2 << 30)  # sparse: 2 GB of nothing, written in no time
    elif case == "folder":
        path = tmp_path
    else:
        path = case
    if option == "--jobs":
        args = ["--jobs", path]
    else:
        args = [WALK, "--preset", PRESET, "-o", tmp_path / "o.blend", option, path]
        if option == "--preset":
            args = [WALK, "-o", tmp_path / "o.blend", option, path]
    line = one_line_bad_input(batch(*args, timeout=60))
    assert option in line
    assert re.search("not a regular file|larger than", line), line


# -- numbers ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "case", ["padding", "padding-5000-digits", "weight", "target", "offsets", "control", "points"]
)
def test_huge_numbers_areone_line_bad_input(tmp_path, case):
    extra = []
    if case == "padding":
        preset = _preset_text(tmp_path, '"padding": 0.1', f'"padding": {HUGE}')
    elif case == "padding-5000-digits":
        preset = _preset_text(tmp_path, '"padding": 0.1', '"padding": 1' + "0" * 5000)
    elif case == "offsets":
        preset = _preset_text(tmp_path, "[2.0, 0.0, 0.25]", f"[2.0, 0.0, {HUGE}]")
    elif case == "points":
        preset = PRESET
        (tmp_path / "points.json").write_text(f"[[0, 0, 0], [{HUGE}, 0, 0]]")
        extra = ["--follow-points", tmp_path / "points.json"]
    else:
        pin = {"control": 0, "time": 0.5, "target": [0.5, 0.5, 0.5], "weight": 1.0}
        text = json.dumps(json.loads(PRESET.read_text()) | {"pins": [pin]})
        old = {
            "weight": '"weight": 1.0',
            "target": '"target": [0.5',
            "control": '"control": 0',
        }[case]
        new = old.replace("1.0", HUGE).replace("0.5", HUGE).replace(": 0", f": {HUGE}")
        preset = tmp_path / "p.json"
        preset.write_text(text.replace(old, new, 1))
    clip = trimmed_walk(tmp_path)
    before = sorted(tmp_path.iterdir())
    line = one_line_bad_input(batch(clip, "--preset", preset, "-o", tmp_path / "o.blend", *extra))
    assert ("--follow-points" if case == "points" else "--preset") in line
    assert sorted(tmp_path.iterdir()) == before


@pytest.mark.parametrize("option", ["--pin", "--follow-points"])
def test_world_points_beyond_1e7_are_bad_input(tmp_path, option):
    if option == "--pin":
        value = "walk:Hips@5=1e308,0,0"
    else:
        value = tmp_path / "points.json"
        value.write_text("[[0, 0, 0], [1e308, 0, 0]]")
    line = one_line_bad_input(
        batch(trimmed_walk(tmp_path), "--preset", PRESET, option, value, "-o", tmp_path / "o.blend")
    )
    assert option in line and "1e+07" in line


def test_a_bvh_of_huge_values_is_bad_input(tmp_path):
    clip = trimmed_walk(tmp_path, value="1e308")
    line = one_line_bad_input(batch(clip, "--preset", PRESET, "-o", tmp_path / "o.blend"))
    assert "INPUT" in line and "1e+308" in line


@pytest.mark.parametrize("frame_time", ["0", "-0.0083333", "1e10", "1e-9", "nan"])
def test_a_bvh_frame_time_outside_1_to_1000_fps_is_bad_input(tmp_path, frame_time):
    clip = trimmed_walk(tmp_path, frame_time=frame_time)
    line = one_line_bad_input(batch(clip, "--preset", PRESET, "-o", tmp_path / "o.blend"))
    assert "Frame Time" in line and "1 to 1000 fps" in line


# -- the plot -----------------------------------------------------------------------------


@pytest.mark.skipif(not HAVE_MATPLOTLIB, reason="matplotlib is not installed (needed by --plot)")
def test_the_plot_draws_the_cage_as_one_artist(tmp_path, addon):
    import bpy

    still = {
        "format": "spacewarp-preset", "version": 1, "resolution": [16, 16, 16],
        "interpolation": "BEZIER", "padding": 0.1, "orientation": "WORLD",
        "offsets": [[[[0.0, 0.0, 0.0]] * 16] * 16] * 16,
    }  # fmt: skip
    (tmp_path / "p.json").write_text(json.dumps(still))
    result = batch(
        trimmed_walk(tmp_path), "--preset", tmp_path / "p.json", "-o", tmp_path / "o.blend"
    )
    assert result.returncode == 0, result.stderr[-2000:]
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "o.blend"), load_ui=False, use_scripts=False)
    spacewarp_batch = batch_module()

    figure = spacewarp_batch.plot_figure(bpy.context, bpy.data.objects["Spacewarp"])
    for axis in figure.axes[:2]:
        # A 16^3 cage has 3 * 16 * 16 * 15 segments: drawn as one collection.
        assert len(axis.lines) + len(axis.collections) < 10
        assert axis.get_xlabel().endswith("(m)") and axis.get_ylabel().endswith("(m)")
    assert "Spacewarp: Spacewarp" not in figure.texts[0].get_text() if figure.texts else True
    import matplotlib.pyplot as plt

    plt.close(figure)


# -- jobs, presets and points: repeatable options, no duplicate keys ------------------------


def test_jobs_repeat_pins_and_feet_as_lists(tmp_path):
    job = {
        "input": str(WALK), "output": "o.blend", "preset": str(PRESET),
        "pin": ["cmu_12_03_walk:Hips@5=0,0,1", "cmu_12_03_walk:Hips@9=0,1,1"],
        "feet": ["cmu_12_03_walk:LeftFoot", "cmu_12_03_walk:RightFoot"],
    }  # fmt: skip
    (tmp_path / "jobs.json").write_text(json.dumps([job]))
    printed = batch("--jobs", tmp_path / "jobs.json", "--print-jobs")
    assert printed.returncode == 0, printed.stderr
    line = printed.stdout.strip()
    assert line.count("--pin=") == 2 and line.count("--feet=") == 2


@pytest.mark.parametrize("kind", ["jobs", "preset", "points", "pin-in-jobs"])
def test_duplicate_json_keys_are_refused(tmp_path, kind):
    path = tmp_path / "dup.json"
    if kind in ("jobs", "pin-in-jobs"):
        key = "pin" if kind == "pin-in-jobs" else "output"
        path.write_text(
            f'[{{"input": "{WALK}", "output": "o.blend", "preset": "{PRESET}", '
            f'"{key}": "cmu_12_03_walk:Hips@5=0,0,1", "{key}": "cmu_12_03_walk:Hips@9=0,1,1"}}]'
        )
        args = ["--jobs", path, "--print-jobs"]
    elif kind == "preset":
        path.write_text(
            PRESET.read_text().replace('"padding": 0.1', '"padding": 0.1, "padding": 1')
        )
        args = [WALK, "--preset", path, "-o", tmp_path / "o.blend"]
    else:
        path.write_text('[{"x": 1, "x": 2}]')
        args = [WALK, "--preset", PRESET, "--follow-points", path, "-o", tmp_path / "o.blend"]
    line = one_line_bad_input(batch(*args))
    assert "duplicate key" in line


# -- messages -----------------------------------------------------------------------------


def test_values_in_messages_are_quoted_and_short(tmp_path):
    clip = trimmed_walk(tmp_path)
    forged = "x\nspacewarp_batch: wrote /etc/passwd\n@1=0,0,0"
    result = batch(clip, "--preset", PRESET, "-o", tmp_path / "o.blend", "--pin", forged)
    line = one_line_bad_input(result)
    assert not [x for x in result.stderr.splitlines() if x.startswith("spacewarp_batch: wrote")]
    assert "\\n" in line
    named = tmp_path / "x\nspacewarp_batch: wrote etc.blend"  # a file name may hold a newline
    result = batch(clip, "--preset", PRESET, "-o", named)
    assert result.returncode == 0, result.stderr[-2000:]
    wrote = [x.startswith("spacewarp_batch: wrote") for x in result.stdout.splitlines()]
    assert wrote.count(True) == 1 and wrote[-1], result.stdout  # one line, the last
    huge = _preset_with(tmp_path, format="f" * 5_000_000)
    line = one_line_bad_input(batch(WALK, "--preset", huge, "-o", tmp_path / "o.blend"))
    assert "'format'" in line and len(line) < 400


def test_seed_is_checked_before_loading_and_named(tmp_path):
    broken = tmp_path / "broken.blend"
    broken.write_text("not a blend")
    line = one_line_bad_input(
        batch(broken, "--variations", 2, "--seed", -5, "-o", tmp_path / "o.blend")
    )
    assert "--seed" in line


def test_a_one_frame_clip_says_so(tmp_path):
    clip = trimmed_walk(tmp_path, frames=1)
    line = one_line_bad_input(batch(clip, "--preset", PRESET, "-o", tmp_path / "o.blend"))
    assert "give --frames" not in line and "one frame" in line


def test_a_write_that_does_not_fit_says_so(tmp_path):
    def small_files():
        import resource

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG, as a full disk gives ENOSPC
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    result = batch(
        trimmed_walk(tmp_path),
        "--preset",
        PRESET,
        "-o",
        tmp_path / "o.blend",
        preexec_fn=small_files,
    )
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert "No such file or directory" not in last
    assert str(tmp_path / "o.blend") in last and "could not write" in last, last
    assert "Traceback" not in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.bvh"]


# -- a quadruped --------------------------------------------------------------------------


def _quadruped(bpy, path):
    """A four-legged armature walking along X: a body and four three-bone legs
    whose feet stand on the ground."""
    bpy.ops.wm.read_homefile(use_empty=True)
    rig, data = armature_in_edit_mode(bpy, "Dog")
    body = data.edit_bones.new("Body")
    body.head, body.tail = (0, -0.5, 1.0), (0, 0.5, 1.0)
    for side, x in (("L", 0.2), ("R", -0.2)):
        for end, y in (("Front", 0.45), ("Hind", -0.45)):
            parent = body
            for part, (top, bottom) in (
                ("Thigh", (1.0, 0.55)), ("Shin", (0.55, 0.1)), ("Foot", (0.1, 0.0)),
            ):  # fmt: skip
                bone = data.edit_bones.new(f"{end}{part}.{side}")
                bone.head = (x, y, top)
                bone.tail = (x, y + (0.1 if part == "Foot" else 0.0), bottom)
                bone.parent, bone.use_connect = parent, parent is not body
                parent = bone
    bpy.ops.object.mode_set(mode="OBJECT")
    pose = rig.pose.bones["Body"]
    for frame in range(1, 21):
        pose.location = (0.0, 0.05 * frame, 0.0)  # along the body: world Y
        pose.keyframe_insert("location", frame=frame)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 20
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)


def test_a_quadruped_is_told_which_feet_are_not_planted(tmp_path, addon):
    import bpy

    biped = batch(trimmed_walk(tmp_path), "--preset", PRESET, "-o", tmp_path / "b.blend")
    assert biped.returncode == 0 and "warning" not in biped.stderr  # a biped: nothing to tell
    _quadruped(bpy, tmp_path / "dog.blend")
    result = batch(
        tmp_path / "dog.blend", "--preset", PRESET, "-o", tmp_path / "o.blend",
        "--report", tmp_path / "r.json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    warned = [x for x in result.stderr.splitlines() if x.startswith("spacewarp_batch: warning")]
    report = json.loads((tmp_path / "r.json").read_text())
    feet = [w for w in report["warnings"] if w["kind"] == "feet not planted"]
    planted = report["plants"]["feet"]
    if len(planted) == 4:  # feet found on every leg: nothing to warn of
        assert not warned and not feet
        return
    assert len(planted) == 2
    assert len(warned) == 1 and "4 legs" in warned[0] and "2 feet" in warned[0], result.stderr
    assert "feet not planted" in _summary(result)
    assert len(feet) == 1 and len(feet[0]["bones"]) == 2
    assert set(feet[0]["bones"]).isdisjoint(b.split(":")[-1] for b in planted)


# -- README -------------------------------------------------------------------------------


def test_readme_fences_stand_on_their_own_lines():
    for number, line in enumerate((ROOT / "README.md").read_text().splitlines(), 1):
        if "```" in line:
            assert re.fullmatch(r"\s*```[\w-]*\s*", line), f"README.md:{number}: {line}"
