"""The batch command under a hostile campaign: outputs named for another
format, exports that carry the hidden source copy, folders swapped during the
run, shell text in farm paths, jobs that overwrite each other, children left
behind, and signals at every stage (SIGHUP and SIGQUIT too). Every run is a
real subprocess, as a pipeline runs it."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import (
    HOSTILE,
    OPENJD,
    PRESET,
    ROOT,
    SHORT,
    TEMPLATE,
    WALK,
    batch,
    files_in,
    needs_openjd,
    one_line_bad_input,
    processes_with,
    walk_baked_to_fbx,
    write_jobs,
)
from scenes import played_heads

pytestmark = pytest.mark.blender


# -- outputs named as asked -------------------------------------------------------------


@pytest.mark.parametrize(
    ("flag", "name", "hint"),
    [
        ("-o", "run.fbx", "--export-fbx"),
        ("-o", "run.bvh", "--export-bvh"),
        ("-o", "run.json", "OUT.blend"),
        ("--export-fbx", "run.blend", ".fbx"),
        ("--export-bvh", "run.fbx", ".bvh"),
    ],
)
def test_an_output_named_for_another_format_is_refused(tmp_path, clip, flag, name, hint):
    source, original = clip
    args = [source, *SHORT, "-o", tmp_path / "out.blend"]
    if flag == "-o":
        args[-1] = tmp_path / name
    else:
        args += [flag, tmp_path / name]
    line = one_line_bad_input(batch(*args))
    assert hint in line and flag in line, line
    assert files_in(tmp_path) == ["walk.bvh"] and source.read_bytes() == original


def test_an_output_may_not_be_the_preset(tmp_path, clip):
    source, _ = clip
    preset = tmp_path / "p.json"
    shutil.copy(PRESET, preset)
    before = preset.read_bytes()
    args = [source, "--preset", preset, "--frames", "2:20", "-o", tmp_path / "o.blend"]
    line = one_line_bad_input(batch(*args, "--report", preset))
    assert "--report" in line and "--preset" in line
    assert preset.read_bytes() == before


def test_the_fbx_export_holds_the_result_only(tmp_path, addon):
    """One take, the baked motion: not the hidden ``.spacewarp_source`` copy."""
    import bpy

    baked, exported = walk_baked_to_fbx(tmp_path, "--bake", "all-frames")
    frames = [2, 13, 24]
    assert any(a.name.endswith(".spacewarp_source") for a in bpy.data.actions)  # in the .blend
    names = [pb.name for pb in baked.pose.bones]
    expected = played_heads(bpy, baked, frames, names)
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.import_scene.fbx(filepath=str(exported)) == {"FINISHED"}
    takes = [a.name for a in bpy.data.actions]
    assert len(takes) == 1 and "spacewarp_source" not in takes[0], takes
    again = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
    assert set(names) <= {pb.name for pb in again.pose.bones}  # and the importer's end bones
    np.testing.assert_allclose(played_heads(bpy, again, frames, names), expected, atol=2e-3)


def test_the_fbx_export_of_variations_holds_the_variations(tmp_path, addon):
    import bpy

    out, exported = tmp_path / "v.blend", tmp_path / "v.fbx"
    args = [WALK, "--variations", 2, "--frames", "2:12", "-o", out, "--export-fbx", exported]
    result = batch(*args)
    assert result.returncode == 0, result.stderr[-3000:]
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.import_scene.fbx(filepath=str(exported)) == {"FINISHED"}
    takes = sorted(a.name for a in bpy.data.actions)
    assert len(takes) == 2 and all(".var0" in t for t in takes), takes


# -- the output folder swapped during the run --------------------------------------------


@pytest.mark.parametrize("when", ["swap-before-write", "swap-at-commit"])
def test_an_output_folder_swapped_for_a_link_to_the_input_folder_writes_nothing(tmp_path, when):
    """The race: ``out`` checked, then replaced by a link to the input's folder
    before the outputs are written, or before they are renamed."""
    inputs, outputs = tmp_path / "in", tmp_path / "out"
    inputs.mkdir()
    outputs.mkdir()
    source = inputs / "walk.bvh"
    shutil.copy(WALK, source)
    original = source.read_bytes()
    args = [when, f"{outputs}={inputs}", source, *SHORT, "-o", outputs / "walk.blend"]
    result = batch(*args, "--export-bvh", outputs / "walk.bvh", script=HOSTILE)
    assert result.returncode == 1, result.stdout + result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    assert "changed during the run" in result.stderr.strip().splitlines()[-1]
    assert source.read_bytes() == original
    assert files_in(inputs) == ["walk.bvh"]
    assert files_in(tmp_path / "out.moved") == []  # no output, no temporary


# -- the farm template --------------------------------------------------------------------


@needs_openjd
def test_the_farm_template_runs_no_shell_text_from_its_paths(tmp_path):
    """Folders named with shell syntax are only names: the job runs, nothing else."""
    checkout = tmp_path / "c$(id>&2)'\"x"
    checkout.symlink_to(ROOT, target_is_directory=True)
    folder = tmp_path / 'j$(id>&2)`id>&2`"y'
    folder.mkdir()
    shutil.copy(WALK, folder / "walk.bvh")
    jobs = [{"input": "walk.bvh", "preset": str(PRESET), "frames": "2:12", "output": "w.blend"}]
    params = {
        "Jobs": str(write_jobs(folder, jobs)),
        "JobCount": 1,
        "Checkout": str(checkout),
        "Python": f"'{sys.executable}' -X \"utf8\"",  # quoted words, as xargs reads them
    }
    run = subprocess.run(
        [OPENJD, "run", str(TEMPLATE), "--job-param", json.dumps(params)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "spacewarp_batch: wrote" in run.stdout
    assert (folder / "w.blend").is_file()
    assert "uid=" not in run.stdout + run.stderr  # id never ran


# -- jobs that overwrite each other --------------------------------------------------------


#: (case, what it changes in job 1 and in job 2, the refusal's words)
OVERWRITES = [
    ("same-output", {}, {"output": "x.blend"}, "also job 1's output"),
    ("same-output-through-a-link", {}, {"output": "sub/x.blend"}, "also job 1's output"),
    ("swapped", {"output": "b.blend"}, {"output": "a.blend"}, "job 2's input"),
    ("report-is-another-input", {}, {"report": "sub/a.blend"}, "job 1's input"),
    (
        "output-is-another-preset",
        {"preset": "walk.bvh"},
        {"export_bvh": "walk.bvh"},
        "job 1's input",
    ),
    ("report-is-the-jobs-file", {}, {"report": "jobs.json"}, "the jobs file itself"),
]


@pytest.mark.parametrize(
    ("case", "first", "second", "message"), OVERWRITES, ids=[row[0] for row in OVERWRITES]
)
def test_jobs_that_write_over_each_other_are_refused_and_nothing_runs(
    tmp_path, case, first, second, message
):
    for name in ("a.blend", "b.blend"):
        (tmp_path / name).write_bytes(b"an input " + name.encode())
    shutil.copy(PRESET, tmp_path / "p.json")
    (tmp_path / "sub").symlink_to(tmp_path, target_is_directory=True)
    one = {"input": "a.blend", "output": "x.blend", "preset": "p.json", **first}
    two = {"input": "b.blend", "output": "y.blend", "preset": "p.json", **second}
    if "walk.bvh" in one.values():
        shutil.copy(WALK, tmp_path / "walk.bvh")
    path = write_jobs(tmp_path, [one, two])
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    # Run, printed for a farm, or one job of it: refused all the same.
    for extra in ([], ["--print-jobs"], ["--job-index", 1]) if case == "swapped" else ([],):
        result = batch("--jobs", path, *extra)
        line = one_line_bad_input(result)
        assert message in line, line
        assert result.stdout == ""  # no job ran or was printed
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


def test_workers_are_capped_with_a_clear_message(tmp_path, clip):
    source, _ = clip
    jobs = [{"input": str(source), "output": str(tmp_path / "o.blend"), "preset": str(PRESET)}]
    cap = (os.cpu_count() or 1) * 4
    line = one_line_bad_input(batch("--jobs", write_jobs(tmp_path, jobs), "--workers", cap + 1))
    assert f"at most {cap}" in line and "CPU" in line
    assert files_in(tmp_path) == ["jobs.json", "walk.bvh"]


# -- children never outlive the run ------------------------------------------------------------


def test_a_job_that_cannot_start_stops_the_others_in_one_line(tmp_path):
    """Out of file handles (EMFILE) half-way through starting the jobs: one
    line, exit 1, and no child left running."""
    marker = f"spacewarp-sleeper-{tmp_path.name}"
    driver = f"""
import resource, sys
sys.path.insert(0, {str(ROOT / "scripts")!r})
import spacewarp_batch
sleeper = [sys.executable, "-c", "import time; time.sleep(60)", {marker!r}]
import os
used, hard = len(os.listdir("/proc/self/fd")), resource.getrlimit(resource.RLIMIT_NOFILE)[1]
resource.setrlimit(resource.RLIMIT_NOFILE, (used + 12, hard))
sys.exit(spacewarp_batch._run_processes([sleeper] * 20, workers=20))
"""
    result = subprocess.run(
        [sys.executable, "-c", driver], capture_output=True, text=True, timeout=60
    )
    try:
        assert result.returncode == 1, result.stdout + result.stderr
        assert "Traceback" not in result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "could not start job" in lines[0], lines
        assert "Too many open files" in lines[0]
        time.sleep(0.3)
        assert processes_with(marker) == ""
    finally:  # the test's own sleepers, by id, should any be left
        for pid in processes_with(marker).split():
            os.kill(int(pid), signal.SIGKILL)


# -- signals at every stage ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("where", "name", "status"),
    [
        ("io_scene_fbx.export_fbx_bin.save", "SIGTERM", 143),
        ("io_anim_bvh.export_bvh.save", "SIGHUP", 129),
        ("io_anim_bvh.import_bvh.load", "SIGQUIT:SIGTERM", 131),  # a second one as it exits
    ],
)
def test_a_signal_inside_blenders_importer_or_exporter_is_an_interruption(
    tmp_path, clip, where, name, status
):
    source, original = clip
    args = ["signal-in", f"{where}:{name}", source, *SHORT, "-o", tmp_path / "o.blend"]
    args += ["--export-fbx", tmp_path / "o.fbx", "--export-bvh", tmp_path / "o.bvh"]
    result = batch(*args, script=HOSTILE)
    assert result.returncode == status, result.stdout + result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1] == (
        f"spacewarp_batch: interrupted ({name.split(':')[0]}): nothing written"
    )
    assert files_in(tmp_path) == ["walk.bvh"] and source.read_bytes() == original


def test_help_gives_the_exit_codes_of_every_signal_and_the_worker_cap():
    text = batch("--help").stdout
    for needle in (
        "129 by SIGHUP",
        "131 by",
        "SIGQUIT",
        "at most 4 per CPU",
        "--export-fbx a .fbx",
    ):
        assert needle in " ".join(text.split()), needle


@pytest.mark.skipif(sys.platform != "linux", reason="a parent's death signal is Linux's")
def test_jobs_end_when_their_runner_is_killed(tmp_path):
    """SIGKILL cannot be caught: the jobs get SIGTERM from the kernel instead."""
    marker = f"spacewarp-sleeper-{tmp_path.name}"
    driver = f"""
import sys
sys.path.insert(0, {str(ROOT / "scripts")!r})
import spacewarp_batch
marker = "spacewarp-sleeper-" + {tmp_path.name!r}  # not the marker in this command line
sleeper = [sys.executable, "-c", "import time; time.sleep(60)", marker]
spacewarp_batch._run_processes([sleeper] * 3, workers=2)
"""
    runner = subprocess.Popen([sys.executable, "-c", driver], stdin=subprocess.DEVNULL)
    try:
        for _ in range(100):
            if len(processes_with(marker).split()) == 2:
                break
            time.sleep(0.05)
        assert len(processes_with(marker).split()) == 2  # both jobs run
        runner.kill()
        runner.wait()
        for _ in range(40):
            if processes_with(marker) == "":
                break
            time.sleep(0.05)
        assert processes_with(marker) == ""
    finally:  # the test's own sleepers, by id, should any be left
        runner.kill()
        runner.wait()
        for pid in processes_with(marker).split():
            os.kill(int(pid), signal.SIGKILL)
