"""The batch command's last rough edges: a side output on a full disk, names
too long for the file system, long values shown short, a BVH holding fewer
frames than it says, and what a few odd inputs are called. Every run is a real
subprocess."""

import importlib.util
import json
import os

import pytest
from conftest import (
    DATA,
    PRESET,
    SHORT,
    WITH,
    batch,
    batch_module,
    files_in,
    one_line_bad_input,
    trimmed_walk,
)

pytestmark = pytest.mark.blender

HAVE_MATPLOTLIB = importlib.util.find_spec("matplotlib") is not None


# -- C: a side output on a full disk ----------------------------------------------------


@pytest.mark.parametrize(
    ("flag", "name"),
    [
        ("--report", "r.json"),
        ("--export-bvh", "r.bvh"),
        ("--export-fbx", "r.fbx"),
        pytest.param(
            "--plot",
            "r.png",
            marks=pytest.mark.skipif(not HAVE_MATPLOTLIB, reason="--plot needs matplotlib"),
        ),
    ],
)
def test_a_side_output_on_a_full_disk_is_one_line_and_writes_nothing(tmp_path, walk, flag, name):
    out = tmp_path / "out"
    out.mkdir()
    suffix = "." + name.rpartition(".")[2]
    result = batch(
        f"full-disk:{suffix}", walk, *SHORT, "-o", out / "a.blend", flag, out / name, script=WITH
    )
    assert result.returncode == 1, result.stdout + result.stderr[-3000:]
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    lines = [x for x in result.stderr.splitlines() if x.startswith("spacewarp_batch:")]
    assert lines == [
        f"spacewarp_batch: failed: could not write '{out / name}': No space left on device; "
        "nothing written"
    ], result.stderr[-3000:]
    assert files_in(out) == []  # no output, no temporary


# -- D: names too long for the file system ----------------------------------------------


@pytest.mark.parametrize("which", ["input", "output"])
def test_a_name_too_long_is_one_short_line(tmp_path, walk, which):
    source, out = walk, tmp_path / "a.blend"
    if which == "input":
        source = tmp_path / ("B" * 300 + ".bvh")
    else:
        out = tmp_path / ("A" * 100_000 + ".blend")
    result = batch(source, *SHORT, "-o", out, cwd=tmp_path)
    line = one_line_bad_input(result)
    assert "the name is too long" in line, line
    assert len(result.stderr) < 500, result.stderr[:500]
    assert files_in(tmp_path) == ["walk.bvh"]


# -- E: every value a user gave shows short ---------------------------------------------


def test_a_huge_controls_value_shows_short(tmp_path, walk):
    result = batch(walk, *SHORT, "--controls", "A" * 100_000, "-o", tmp_path / "a.blend")
    line = one_line_bad_input(result)
    assert line.startswith("spacewarp_batch: --controls 'AAAA") and "..." in line, line[:300]
    assert len(result.stderr) < 500, result.stderr[:500]


# -- F: a BVH holding fewer frames than it says -----------------------------------------


def _said_frames(path, said):
    """The clip at ``path`` with its ``Frames:`` line saying ``said``."""
    lines = path.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("Frames:"))
    lines[at] = f"Frames: {said}"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_bvh_holding_fewer_frames_than_it_says_is_refused(tmp_path):
    short = _said_frames(trimmed_walk(tmp_path, frames=10), 50)
    result = batch(short, "--preset", PRESET, "-o", tmp_path / "a.blend")
    line = one_line_bad_input(result)
    assert "says Frames: 50 but holds 10" in line, line
    assert files_in(tmp_path) == ["walk.bvh"]


def test_a_bvh_holding_one_frame_more_than_it_says_is_read(tmp_path):
    """As assimp writes them (Blender's boxing clip: 3070 rows under Frames: 3069)."""
    clip = _said_frames(trimmed_walk(tmp_path, frames=20), 19)
    result = batch(clip, "--preset", PRESET, "-o", tmp_path / "a.blend")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "captured 20 frames" in result.stdout, result.stdout


@pytest.mark.parametrize("path", sorted(DATA.glob("*.bvh")), ids=lambda p: p.name)
def test_every_test_clip_says_no_more_frames_than_it_holds(path):
    spacewarp_batch = batch_module()

    spacewarp_batch._check_bvh(path)  # BadInput if not


# -- G: what odd inputs are called ------------------------------------------------------


def test_a_dangling_link_as_output_is_called_one(tmp_path, walk):
    (tmp_path / "a.blend").symlink_to(tmp_path / "gone.blend")
    line = one_line_bad_input(batch(walk, *SHORT, "-o", tmp_path / "a.blend"))
    assert "is a link to nothing" in line and "gone.blend" in line, line
    assert "device" not in line, line
    assert files_in(tmp_path) == ["a.blend", "walk.bvh"]


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("strict", "yes", "'strict' is a flag: true or false, not 'yes'"),
        ("variations", "many", "'variations' must be a whole number, not 'many'"),
        ("location-tolerance", "tiny", "'location-tolerance' must be a number, not 'tiny'"),
        ("bake", "sometimes", "'bake' must be one of keep-keys, all-frames, not 'sometimes'"),
    ],
)
def test_a_jobs_value_of_the_wrong_kind_is_refused_when_the_file_is_read(
    tmp_path, walk, key, value, message
):
    jobs = tmp_path / "jobs.json"
    job = {"input": "walk.bvh", "output": "a.blend", "preset": str(PRESET), key: value}
    jobs.write_text(json.dumps([job]))
    result = batch("--jobs", jobs)
    line = one_line_bad_input(result)
    assert line == f"spacewarp_batch: --jobs: job 1: {message}", line
    assert "usage:" not in result.stderr and "[1/1]" not in result.stdout, result.stdout
    assert files_in(tmp_path) == ["jobs.json", "walk.bvh"]


def test_booleans_are_not_follow_points(tmp_path, walk):
    points = tmp_path / "points.json"
    points.write_text("[[true, false, true], [1, 2, 3], [false, true, false]]")
    out = tmp_path / "a.blend"
    line = one_line_bad_input(batch(walk, *SHORT, "--follow-points", points, "-o", out))
    assert "must be a list of at least two [x, y, z]" in line, line


def test_a_name_that_is_not_utf8_prints_escaped(tmp_path, walk):
    out = os.fsdecode(bytes(tmp_path) + b"/\xff.blend")
    result = batch(walk, *SHORT, "-o", out, "--plants", "off")
    assert result.returncode == 0, result.stderr[-3000:]
    last = result.stdout.splitlines()[-1]
    assert last == f"spacewarp_batch: wrote {tmp_path}/\\xff.blend", last
    assert os.path.exists(out)


# -- A: a signal never leaves the jobs runner waiting on a lock -------------------------


def test_a_signal_while_the_runner_polls_a_job_never_hangs_it(tmp_path, walk):
    """A signal whose handler raised inside ``Popen.poll()`` left the job's wait
    lock taken: stopping that job then waited on it forever (signals blocked)."""
    jobs = tmp_path / "jobs.json"
    job = {"input": "walk.bvh", "preset": str(PRESET), "frames": "2:20"}
    jobs.write_text(json.dumps([job | {"output": f"{n}.blend"} for n in range(3)]))
    result = batch("signal-in-poll", "--jobs", jobs, "--workers", "3", script=WITH, timeout=60)
    assert result.returncode == 130, result.stdout + result.stderr[-3000:]
    assert "spacewarp_batch: interrupted (SIGINT)" in result.stderr, result.stderr[-3000:]
    assert not [name for name in files_in(tmp_path) if name.endswith(".blend")]
