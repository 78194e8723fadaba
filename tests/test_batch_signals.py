"""The batch command's signals and exits, round two: a signal while Blender
starts up (bpy's import, the add-on enabled) unwinds as any other instead of
crashing it. Every run is a real subprocess, as a pipeline runs it."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import (
    BATCH,
    HOSTILE,
    PRESET,
    ROOT,
    SHORT,
    batch,
    files_in,
    one_line_bad_input,
    start_batch,
    write_jobs,
)

pytestmark = pytest.mark.blender

SIGNALS = ROOT / "tests" / "blender_jobs" / "batch_signals.py"


def _interrupted(result, name: str, status: int) -> None:
    """Exit 128 + the signal's number, one line saying so, no traceback, no crash."""
    assert result.returncode == status, result.stdout + result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last == f"spacewarp_batch: interrupted ({name}): nothing written", result.stderr


# -- a signal while Blender starts up ------------------------------------------------------


@pytest.mark.parametrize(
    ("module", "name", "status"),
    [
        ("addon_utils", "SIGINT", 130),  # loaded by bpy's start-up, from C
        ("bpy_extras", "SIGTERM", 143),
        ("addon_utils", "SIGHUP", 129),
        ("spacewarp_addon.ui", "SIGQUIT", 131),  # the add-on being enabled
    ],
)
def test_a_signal_inside_blenders_start_up_is_an_interruption(tmp_path, clip, module, name, status):
    """Was exit 139 (a segfault, nothing on stderr): Python's handler ran inside
    Blender's C start-up code."""
    source, original = clip
    args = ["signal-at-import", f"{module}:{name}", source, *SHORT, "-o", tmp_path / "o.blend"]
    _interrupted(batch(*args, script=SIGNALS), name, status)
    assert files_in(tmp_path) == ["walk.bvh"] and source.read_bytes() == original


@pytest.mark.parametrize(
    ("delay", "signum", "status"),
    [(0.0, signal.SIGINT, 130), (0.3, signal.SIGTERM, 143)],
)
def test_a_signal_from_outside_as_bpy_is_imported_is_an_interruption(
    tmp_path, clip, delay, signum, status
):
    """A signal sent from outside, ``delay`` seconds after ``import bpy`` began:
    it arrives through any of the process's threads (NumPy's among them)."""
    source, _ = clip
    args = ["announce-import", "bpy", source, *SHORT, "-o", tmp_path / "o.blend"]
    process = start_batch(*args, script=SIGNALS)
    try:
        assert process.stdout.readline().strip() == "IMPORTING"
        time.sleep(delay)
        process.send_signal(signum)
        out, err = process.communicate(timeout=120)
    finally:
        process.kill()
        process.wait()
    result = subprocess.CompletedProcess(process.args, process.returncode, out, err)
    _interrupted(result, signal.Signals(signum).name, status)
    assert files_in(tmp_path) == ["walk.bvh"]


# -- Blender's own temporary folder ------------------------------------------------------


@pytest.mark.parametrize("case", ["success", "bad-input-after-load", "sigint", "jobs"])
def test_no_run_leaves_blenders_temporary_folder(tmp_path, clip, case):
    """Was an empty ``$TMPDIR/blender_XXXXXX`` after every run and every job:
    the batch ends with os._exit, which skips Blender's own clean-up."""
    source, _ = clip
    temporary = tmp_path / "tmp"
    (temporary / "blender_other").mkdir(parents=True)  # another Blender's: left alone
    env = {**os.environ, "TMPDIR": str(temporary)}
    args, script, status = [source, *SHORT, "-o", tmp_path / "o.blend"], BATCH, 0
    if case == "bad-input-after-load":
        args += ["--controls", "walk:NoSuchBone"]
        status = 2
    elif case == "sigint":
        args = ["signal-in", "io_anim_bvh.import_bvh.load:SIGINT", *args]
        script, status = HOSTILE, 130
    elif case == "jobs":
        jobs = [
            {"input": str(source), "output": str(tmp_path / f"j{n}.blend"), "preset": str(PRESET),
             "frames": "2:12"}
            for n in range(2)
        ]  # fmt: skip
        (tmp_path / "jobs.json").write_text(json.dumps(jobs))
        args = ["--jobs", tmp_path / "jobs.json", "--workers", 2]
    result = batch(*args, script=script, env=env)
    assert result.returncode == status, result.stdout + result.stderr[-3000:]
    if case == "bad-input-after-load":
        assert "NoSuchBone" in result.stderr
    assert files_in(temporary) == ["blender_other"]


# -- a signal after the outputs are in place, and --jobs interrupted ------------------------


def test_a_signal_after_every_output_is_in_place_says_what_was_written(tmp_path, clip):
    """Was "interrupted (SIGTERM): nothing written", exit 143, with the outputs
    there: a --jobs run then printed no "done" line for them."""
    source, _ = clip
    out, report = tmp_path / "o.blend", tmp_path / "r.json"
    args = ["signal-after-commit", "SIGTERM", source, *SHORT, "-o", out, "--report", report]
    result = batch(*args, script=SIGNALS)
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    assert "Traceback" not in result.stderr and "nothing written" not in result.stderr
    assert "SIGTERM after every output was written" in result.stderr
    assert result.stdout.strip().splitlines()[-1] == f"spacewarp_batch: wrote {out}, {report}"
    assert out.exists() and json.loads(report.read_text())["output"] == str(out)


#: A stand-in for a batch job that runs until stopped, as the batch does:
#: SIGTERM -> its line, exit 143.
SLOW_JOB = (
    "import signal, sys, time\n"
    "def stop(*_):\n"
    "    print('spacewarp_batch: interrupted (SIGTERM): nothing written', flush=True)\n"
    "    sys.exit(143)\n"
    "signal.signal(signal.SIGTERM, stop)\n"
    "print('READY', flush=True)\n"
    "time.sleep(60)\n"
)


def test_jobs_interrupted_say_which_finished_and_which_were_stopped(tmp_path):
    """Job 1 done, job 2 running, job 3 waiting when SIGINT comes: was "interrupted
    (SIGINT): nothing written" (job 1's file stays) and no summary."""
    done = tmp_path / "done.txt"
    quick = f"open({str(done)!r}, 'w').write('x'); print('spacewarp_batch: wrote {done}')"
    driver = f"""
import sys
sys.path.insert(0, {str(ROOT / "scripts")!r})
import spacewarp_batch
spacewarp_batch.catch_signals()
jobs = [[sys.executable, "-c", {quick!r}], [sys.executable, "-c", {SLOW_JOB!r}]]
spacewarp_batch.exit_now(spacewarp_batch._run_processes([*jobs, jobs[1]], workers=1))
"""
    process = subprocess.Popen(
        [sys.executable, "-c", driver],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    try:
        first = process.stdout.readline().strip()
        assert first.startswith(f"[1/3] job 1: done: spacewarp_batch: wrote {done}"), first
        time.sleep(0.5)  # job 2 runs, job 3 waits for the worker
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=30)
    finally:
        process.kill()
        process.wait()
    assert process.returncode == 130, out + err
    assert "Traceback" not in err
    lines = out.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith("[2/3] job 2: stopped (exit "), lines
    assert lines[-1] == (
        "spacewarp_batch: 3 jobs: 1 done, 0 bad input, 0 failed, 1 stopped, 1 not started"
    )
    assert err.strip().splitlines()[-1] == (
        "spacewarp_batch: interrupted (SIGINT): job 1 done (its outputs are complete and "
        "stay); job 2 stopped (nothing of theirs written); job 3 not started"
    )
    assert done.exists()


def test_jobs_interrupted_print_a_done_line_for_every_output_there(tmp_path, clip):
    """Real jobs, SIGINT once the first ends: every job whose output exists has
    its "done" line, no other job wrote anything, and the summary adds up."""
    source, _ = clip
    jobs = [
        {"input": str(source), "output": str(tmp_path / f"j{n}.blend"), "preset": str(PRESET),
         "frames": "2:12" if n == 1 else "2:200", "bake": "all-frames"}
        for n in range(1, 4)
    ]  # fmt: skip
    process = start_batch("--jobs", write_jobs(tmp_path, jobs), "--workers", 2)
    try:
        first = process.stdout.readline().strip()
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=60)
    finally:
        process.kill()
        process.wait()
    assert process.returncode == 130, first + out + err
    assert "Traceback" not in err
    lines = [first, *out.strip().splitlines()]
    written = {name for name in files_in(tmp_path) if name.endswith(".blend")}
    said_done = {
        Path(line.rsplit("wrote ", 1)[1].split(" (")[0]).name
        for line in lines
        if ": done: spacewarp_batch: wrote " in line
    }
    assert said_done == written and written, lines
    assert not [name for name in files_in(tmp_path) if name.startswith(".spacewarp-")]
    summary = lines[-1]
    assert summary.startswith(f"spacewarp_batch: 3 jobs: {len(written)} done, 0 bad input"), lines
    assert "stopped" in summary and "not started" in summary
    assert err.strip().splitlines()[-1].startswith("spacewarp_batch: interrupted (SIGINT): job")


# -- --jobs: checked before any job starts, each error once, lines counted as jobs end ------


def _jobs_file(tmp_path, source, outputs, **extra) -> Path:
    jobs = [
        {"input": str(source), "output": str(out), "preset": str(PRESET), "frames": "2:12",
         **extra.get(str(n), {})}
        for n, out in enumerate(outputs, 1)
    ]  # fmt: skip
    path = tmp_path / "jobs.json"
    path.write_text(json.dumps(jobs))
    return path


def test_a_job_output_in_a_missing_folder_is_bad_input_before_any_job_runs(tmp_path, clip):
    source, _ = clip
    outputs = [tmp_path / "a.blend", tmp_path / "missing" / "b.blend"]
    line = one_line_bad_input(batch("--jobs", _jobs_file(tmp_path, source, outputs)))
    missing = tmp_path / "missing"
    assert line == f"spacewarp_batch: --jobs: job 2: --output: the folder {missing} does not exist"
    assert files_in(tmp_path) == ["jobs.json", "walk.bvh"]  # job 1 never ran


def test_job_lines_count_jobs_as_they_end_and_say_each_error_once(tmp_path, clip):
    """Job 2 fails at once (a bad --frames), job 1 after a full run: the first
    line is "[1/2] job 2: ..." (was "[2/2] ..."), and its error is printed once
    (was twice: on the line and again from the job's own stderr)."""
    source, _ = clip
    outputs = [tmp_path / "a.blend", tmp_path / "b.blend"]
    path = _jobs_file(tmp_path, source, outputs, **{"2": {"frames": "9:3"}})
    result = batch("--jobs", path, "--workers", 2)
    assert result.returncode == 2, result.stdout + result.stderr[-3000:]
    lines = result.stdout.strip().splitlines()
    assert lines[0].startswith("[1/2] job 2: bad input (exit 2): spacewarp_batch: --frames"), lines
    assert lines[1].startswith(f"[2/2] job 1: done: spacewarp_batch: wrote {outputs[0]}"), lines
    assert lines[2] == "spacewarp_batch: 2 jobs: 1 done, 1 bad input, 0 failed"
    error = lines[0].split(": ", 2)[2].rsplit(" (about", 1)[0]
    assert (result.stdout + result.stderr).count(error) == 1, result.stdout + result.stderr
    assert result.stderr == ""  # the job said nothing but its one line


def test_help_and_readme_say_what_the_job_lines_count():
    text = " ".join(batch("--help").stdout.split())
    readme = " ".join((ROOT / "README.md").read_text().split())
    for needle in ("[ended/total] job N", "jobs ended so far"):
        assert needle in text and needle in readme, needle
