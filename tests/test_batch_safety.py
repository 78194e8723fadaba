"""The batch command never loses data and never lies about success: checked
outputs, all-or-nothing writes, signals, permissions, bad input, many jobs.
Every run is a real subprocess, as a pipeline runs it."""

import importlib.util
import json
import os
import shutil
import signal
import stat
import sys
import time

import pytest
from conftest import (
    PRESET,
    SHORT,
    WALK,
    WITH,
    batch,
    batch_module,
    files_in,
    lines_until_stalled,
    one_line_bad_input,
    processes_with,
    start_batch,
    write_jobs,
)

pytestmark = pytest.mark.blender


@pytest.mark.parametrize(
    "case",
    [
        "report-is-input",
        "plot-is-input",
        "bvh-is-input",
        "output-links-to-input",
        "output-spelled-otherwise",
        "report-is-output",
        "report-is-a-folder",
        "report-is-a-fifo",
        "report-is-stdout",
    ],
)
def test_outputs_that_are_the_input_each_other_or_not_files_are_bad_input(tmp_path, clip, case):
    source, original = clip
    out = tmp_path / "out.blend"
    args = [source, "--preset", PRESET, "--frames", "2:40", "-o", out]
    if case == "report-is-input":
        args += ["--report", source]
    elif case == "plot-is-input":
        args += ["--plot", source]
    elif case == "bvh-is-input":
        args += ["--export-bvh", source]
    elif case == "output-links-to-input":
        (tmp_path / "link.blend").symlink_to(source)
        args[-1] = tmp_path / "link.blend"
    elif case == "output-spelled-otherwise":
        (tmp_path / "sub").mkdir()
        args[-1] = f"{tmp_path}/sub/../walk.bvh"
    elif case == "report-is-output":
        args += ["--report", tmp_path / "." / "out.blend"]
    elif case == "report-is-a-folder":
        (tmp_path / "r.json").mkdir()
        args += ["--report", tmp_path / "r.json"]
    elif case == "report-is-a-fifo":
        os.mkfifo(tmp_path / "r.json")
        args += ["--report", tmp_path / "r.json"]
    elif case == "report-is-stdout":
        args += ["--report", "/dev/stdout"]
    before = files_in(tmp_path)
    one_line_bad_input(batch(*args))
    assert source.read_bytes() == original
    assert files_in(tmp_path) == before
    if case == "report-is-a-fifo":
        assert stat.S_ISFIFO(os.stat(tmp_path / "r.json").st_mode)


@pytest.mark.parametrize("mode", ["fail-plot", "fail-rename"])
def test_a_failed_step_writes_nothing_and_keeps_what_was_there(tmp_path, clip, mode):
    source, _ = clip
    out = tmp_path / "out.blend"
    out.write_bytes(b"an earlier result")
    args = [mode, source, "--preset", PRESET, "--frames", "2:30", "-o", out]
    args += ["--report", tmp_path / "r.json", "--export-bvh", tmp_path / "o.bvh"]
    if mode == "fail-plot":
        pytest.importorskip("matplotlib", reason="matplotlib is not installed (needed by --plot)")
        args += ["--plot", tmp_path / "p.png"]
    result = batch(*args, script=WITH)
    assert result.returncode == 1, result.stderr[-2000:]
    assert out.read_bytes() == b"an earlier result"
    assert files_in(tmp_path) == ["out.blend", "walk.bvh"]  # no temporary, no partial output


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_the_run_cleans_up_and_says_so(tmp_path, clip, signum, status):
    source, _ = clip
    out = tmp_path / "out.blend"
    args = ["stall-commit", source, "--preset", PRESET, "--frames", "2:30", "-o", out]
    process = start_batch(*args, "--report", tmp_path / "r.json", script=WITH)
    try:
        lines = lines_until_stalled(process)
        assert lines[0].startswith("spacewarp_batch: captured") and lines[-1] == "STALLED"
        assert any(name.startswith(".spacewarp-") for name in files_in(tmp_path))
        sent = time.perf_counter()
        process.send_signal(signum)
        assert process.wait(timeout=10) == status
        assert time.perf_counter() - sent < 3.0
    finally:
        process.kill()
        process.wait()
    assert "interrupted" in process.stderr.read()
    assert files_in(tmp_path) == ["walk.bvh"]


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGHUP, 129), (signal.SIGQUIT, 131)])
def test_sighup_and_sigquit_during_the_write_leave_no_temporary(tmp_path, clip, signum, status):
    source, _ = clip
    args = ["stall-commit", source, *SHORT, "-o", tmp_path / "out.blend"]
    process = start_batch(*args, "--export-bvh", tmp_path / "o.bvh", script=WITH)
    try:
        lines = lines_until_stalled(process)
        assert lines[-1] == "STALLED", lines
        assert len([n for n in files_in(tmp_path) if n.startswith(".spacewarp-")]) == 2
        process.send_signal(signum)
        assert process.wait(timeout=10) == status
    finally:
        process.kill()
        process.wait()
    assert "interrupted" in process.stderr.read()
    assert files_in(tmp_path) == ["walk.bvh"]


def test_jobs_stop_their_children_on_sigterm(tmp_path, clip):
    source, _ = clip
    jobs = [
        {"input": str(source), "preset": str(PRESET), "bake": "all-frames",
         "output": str(tmp_path / f"job{i}.blend"), "export_fbx": str(tmp_path / f"job{i}.fbx")}
        for i in range(4)
    ]  # fmt: skip
    process = start_batch("--jobs", write_jobs(tmp_path, jobs), "--workers", 1)
    time.sleep(1.5)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=15) == 143
    time.sleep(0.5)
    assert processes_with(tmp_path).strip() == ""
    # At most the jobs that ended before the signal wrote their files; nothing half.
    left = files_in(tmp_path)
    assert not [name for name in left if name.startswith(".spacewarp-")]
    assert len([name for name in left if name.endswith(".blend")]) < len(jobs)


def test_jobs_stop_their_children_on_sighup(tmp_path, clip):
    source, _ = clip
    jobs = [
        {"input": str(source), "preset": str(PRESET), "bake": "all-frames",
         "output": str(tmp_path / f"job{i}.blend")}
        for i in range(3)
    ]  # fmt: skip
    process = start_batch("--jobs", write_jobs(tmp_path, jobs), "--workers", 2)
    try:
        time.sleep(1.5)
        assert processes_with(tmp_path / "job0.blend").strip()  # the first job runs
        process.send_signal(signal.SIGHUP)
        assert process.wait(timeout=15) == 129
        time.sleep(0.3)
        assert processes_with(tmp_path) == ""
    finally:
        process.kill()
        process.wait()
    assert not [name for name in files_in(tmp_path) if name.startswith(".spacewarp-")]


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_outputs_get_the_permissions_of_the_umask(tmp_path, clip, umask):
    source, _ = clip
    outputs = {"-o": "out.blend", "--report": "r.json"}
    outputs |= {"--export-bvh": "out.bvh", "--export-fbx": "out.fbx"}
    if importlib.util.find_spec("matplotlib") is not None:  # optional, for --plot
        outputs["--plot"] = "p.png"
    args = [source, "--preset", PRESET, "--frames", "2:20"]
    for flag, name in outputs.items():
        args += [flag, tmp_path / name]
    result = batch(*args, preexec_fn=lambda: os.umask(umask))
    assert result.returncode == 0, result.stderr[-2000:]
    for name in outputs.values():
        assert stat.S_IMODE(os.stat(tmp_path / name).st_mode) == 0o666 & ~umask, name
    # Quiet by default (a progress line, no importer chatter); the last line
    # names every file written.
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 3 and lines[0].startswith("spacewarp_batch: captured 19 frames of 1 ")
    assert lines[1].startswith("spacewarp_batch: feet planted: ")  # the feet the bake kept
    assert lines[2].startswith("spacewarp_batch: wrote ")
    written = lines[2].removeprefix("spacewarp_batch: wrote ").split(", ")
    assert sorted(written) == sorted(str(tmp_path / n) for n in outputs.values())


def _bvh_with_nan(tmp_path):
    text = WALK.read_text().splitlines()
    start = next(i for i, line in enumerate(text) if line.startswith("Frame Time"))
    values = text[start + 5].split()
    values[4] = "nan"
    text[start + 5] = " ".join(values)
    (tmp_path / "nan.bvh").write_text("\n".join(text) + "\n")
    return tmp_path / "nan.bvh"


def _preset_with(tmp_path, **fields):
    data = json.loads(PRESET.read_text()) | fields
    (tmp_path / "p.json").write_text(json.dumps(data))
    return tmp_path / "p.json"


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("empty-blend", "not a readable .blend"),
        ("truncated-blend", "not a readable .blend"),
        ("text-blend", "not a readable .blend"),
        ("text-bvh", "is not a BVH file"),
        ("text-fbx", "could not import"),
        ("nan-bvh", "non-finite"),
        ("deep-json", "nested too deeply"),
        ("latin1-json", "not UTF-8"),
        ("resolution-65", "from 2 to 64"),
        ("padding-1e9", "'padding': expected a number from 0 to 10"),
        ("bvh-without-armature", "--export-bvh: no armature"),
        ("no-overlap", "outside the clip"),
        ("too-many-frames", "more than 100,000"),
        ("tolerance-nan", "expected a number > 0"),
    ],
)
def test_bad_input_is_one_clear_line_and_exit_2(tmp_path, addon, case, message):
    import bpy

    source, preset, extra = WALK, PRESET, []
    if case in ("empty-blend", "truncated-blend", "text-blend"):
        source = tmp_path / "in.blend"
        if case == "truncated-blend":
            bpy.ops.wm.read_homefile(use_empty=True)
            bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "whole.blend"), copy=True)
            data = (tmp_path / "whole.blend").read_bytes()
            (tmp_path / "whole.blend").unlink()
            source.write_bytes(data[: len(data) // 3])
        else:
            source.write_bytes(b"" if case == "empty-blend" else b"just some text\n")
    elif case in ("text-bvh", "text-fbx"):
        source = tmp_path / f"in.{case[-3:]}"
        source.write_text("HIERARCHY? no, a shopping list\n")
    elif case == "nan-bvh":
        source = _bvh_with_nan(tmp_path)
    elif case == "deep-json":
        preset = tmp_path / "p.json"
        preset.write_text("[" * 100000 + "]" * 100000)
    elif case == "latin1-json":
        preset = tmp_path / "p.json"
        preset.write_bytes(
            '{"format": "spacewarp-preset", "note": "d\u00e9j\u00e0"}'.encode("latin-1")
        )
    elif case == "resolution-65":
        preset = _preset_with(tmp_path, resolution=[65, 4, 4])
    elif case == "padding-1e9":
        preset = _preset_with(tmp_path, padding=1e9)
    elif case == "bvh-without-armature":
        bpy.ops.wm.read_homefile(use_empty=True)
        empty = bpy.data.objects.new("Prop", None)
        bpy.context.scene.collection.objects.link(empty)
        for frame in (1, 20):
            empty.location = (frame * 0.1, 0, 0)
            empty.keyframe_insert("location", frame=frame)
        source = tmp_path / "prop.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(source), copy=True)
        extra = ["--controls", "Prop", "--export-bvh", tmp_path / "out.bvh"]
    elif case == "no-overlap":
        extra = ["--frames", "600:900"]  # the clip spans 1 to 566
    elif case == "too-many-frames":
        extra = ["--frames", "1:1000000"]
    elif case == "tolerance-nan":
        extra = ["--location-tolerance", "nan"]
    before = files_in(tmp_path)
    line = one_line_bad_input(batch(source, "--preset", preset, "-o", tmp_path / "o.blend", *extra))
    assert message in line
    assert files_in(tmp_path) == before


def test_the_default_range_is_the_clip_and_an_overlapping_range_is_accepted(tmp_path, addon):
    import bpy

    import numpy as np

    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture

    result = batch(
        WALK, "--preset", PRESET, "-o", tmp_path / "a.blend", "--report", tmp_path / "a.json"
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((tmp_path / "a.json").read_text())["settings"]["frames"] == [1, 566]
    result = batch(
        WALK, "--preset", PRESET, "--frames", "500:600", "--bake", "all-frames",
        "-o", tmp_path / "b.blend", "--report", tmp_path / "b.json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((tmp_path / "b.json").read_text())["settings"]["frames"] == [500, 600]
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "b.blend"), load_ui=False, use_scripts=False)
    rig = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
    held = capture(bpy.context, [ControlRef(rig.name, "Hips")], range(566, 601)).world_matrices()
    np.testing.assert_allclose(held, np.broadcast_to(held[:1], held.shape), atol=1e-6)


def test_help_shows_defaults_exit_codes_jobs_and_an_example():
    result = batch("--help")
    assert result.returncode == 0
    text = result.stdout
    for needle in (
        "-o OUT.blend",
        "(default: 0.001)",
        "exit status:",
        "130",
        "jobs file",
        "example:",
    ):
        assert needle in text, needle
    assert text.splitlines()[0].startswith("usage: spacewarp_batch.py INPUT -o OUT.blend")


@pytest.mark.parametrize(
    ("job", "message"),
    [
        ({"input": "walk.bvh", "output": "o.blend", "colour": "red"}, "unknown option 'colour'"),
        ({"input": "walk.bvh", "output": "o.blend", "jobs": "other.json"}, "unknown option 'jobs'"),
        ({"input": "walk.bvh", "output": "o.blend", "frames": ["1:2"]}, "must be a string"),
        ({"output": "o.blend"}, "needs at least 'input' and 'output'"),
    ],
)
def test_a_malformed_jobs_file_is_bad_input(tmp_path, job, message):
    line = one_line_bad_input(batch("--jobs", write_jobs(tmp_path, [job])))
    assert message in line


def test_jobs_resolve_paths_from_their_folder_and_no_value_becomes_a_flag(tmp_path, clip):
    folder = tmp_path / "jobs"
    folder.mkdir()
    shutil.copy(PRESET, folder / "p.json")
    good = {"input": "../walk.bvh", "output": "a.blend", "preset": "p.json", "frames": "2:20"}
    flag = {"input": "--help", "output": "b.blend", "preset": "p.json"}
    path = write_jobs(folder, [good, flag])
    printed = batch("--jobs", path, "--print-jobs", cwd="/")
    assert printed.returncode == 0
    lines = printed.stdout.strip().splitlines()
    assert len(lines) == 2 and f"{folder}/../walk.bvh" in lines[0]
    assert f"--output={folder}/a.blend" in lines[0]
    result = batch("--jobs", path, "--workers", 2, cwd="/")
    assert result.returncode == 2, result.stdout + result.stderr[-2000:]
    assert (folder / "a.blend").exists() and not (folder / "b.blend").exists()
    assert "usage:" not in result.stdout
    assert "] job 2: bad input (exit 2)" in result.stdout
    assert result.stdout.strip().splitlines()[-1] == (
        "spacewarp_batch: 2 jobs: 1 done, 1 bad input, 0 failed"
    )
    single = batch("--jobs", path, "--job-index", 1, cwd="/")
    assert single.returncode == 0, single.stderr[-2000:]
    assert one_line_bad_input(batch("--jobs", path, "--workers", 0))
    assert "expected 1 to 2" in one_line_bad_input(batch("--jobs", path, "--job-index", 3))


def test_a_job_killed_by_a_signal_fails_the_whole_run(capsys):
    spacewarp_batch = batch_module()

    killed = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"]
    fine = [sys.executable, "-c", "print('fine')"]
    assert spacewarp_batch._run_processes([killed, fine], workers=2) == 1
    out = capsys.readouterr().out
    assert "failed (exit -9)" in out
    assert out.strip().splitlines()[-1] == "spacewarp_batch: 2 jobs: 1 done, 0 bad input, 1 failed"


def test_explicit_interpolation_is_used_for_a_plain_lattice_and_names_hold_colons(tmp_path, addon):
    import bpy

    import numpy as np
    from scenes import chain_armature

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.frame_end = 40
    rig = chain_armature(bpy, "char:rig", np.random.default_rng(5))
    rig.pose.bones["bone1"].name = "mixamorig:Spine"
    cage = bpy.data.objects.new("Cage", bpy.data.lattices.new("Cage"))
    bpy.context.scene.collection.objects.link(cage)
    cage.scale = (6, 6, 6)
    for point in cage.data.points:
        point.co_deform = np.array(point.co) * 1.05
    source = tmp_path / "rig.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(source), copy=True)
    args = [source, "--lattice", "Cage", "--controls", "char:rig:mixamorig:*", "-o"]
    result = batch(
        *args, tmp_path / "o.blend", "--interpolation", "BEZIER", "--report", tmp_path / "r.json"
    )
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["settings"]["interpolation"] == "BEZIER"
    assert report["settings"]["controls"] == ["char:rig:mixamorig:Spine"]
    assert report["controls"][0]["keys_after"] > 0


def test_the_bvh_export_stands_in_for_the_source(tmp_path, addon):
    """Same frame rate, the source's axes, rotation-only joints below the root:
    imported as the source was, it is the baked armature."""
    import bpy

    import numpy as np

    out, exported = tmp_path / "w.blend", tmp_path / "w.bvh"
    args = [WALK, "--preset", PRESET, "--frames", "2:80", "--bake", "all-frames", "-o", out]
    result = batch(*args, "--export-bvh", exported)
    assert result.returncode == 0, result.stderr[-3000:]
    text = exported.read_text()

    def frame_time(document):
        line = next(line for line in document.splitlines() if line.startswith("Frame Time"))
        return float(line.split(":")[1])

    assert abs(frame_time(text) - frame_time(WALK.read_text())) < 1e-6  # 120 fps in and out
    channels = [line.split()[1] for line in text.splitlines() if "CHANNELS" in line]
    assert channels[0] == "6" and set(channels[1:]) == {"3"}

    def world_heads(rig, frames):
        out = []
        for frame in frames:
            bpy.context.scene.frame_set(frame)
            out.append([rig.matrix_world @ pb.head for pb in rig.pose.bones])
        return np.array(out)

    frames = [2, 30, 55, 80]
    bpy.ops.wm.open_mainfile(filepath=str(out), load_ui=False, use_scripts=False)
    baked = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
    expected = world_heads(baked, frames)
    names = [pb.name for pb in baked.pose.bones]
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(exported), frame_start=2)
    again = bpy.context.active_object
    assert [pb.name for pb in again.pose.bones] == names
    np.testing.assert_allclose(world_heads(again, frames), expected, atol=2e-3)
