"""The batch command against a second hostile tester's inputs: outputs that are
links (to a process's stdout, to a FIFO), a curve with no splines, a preset's
huge offset, a jobs option spelled two ways, broken BVH rows, argparse's own
errors, a mesh given as --lattice, an object-only --controls. Each bad input
exits 2 with one line and changes nothing. Every run is a real subprocess."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import (
    BATCH,
    PRESET,
    SHORT,
    WALK,
    batch,
    batch_module,
    files_in,
    one_line_bad_input,
    trimmed_walk,
    write_jobs,
)

pytestmark = pytest.mark.blender


#: Builds the odd scene in its own process: resetting this one's would unload
#: the add-on the session's other tests use.
ODD_SCENE = """
import sys, bpy
walk, path = sys.argv[1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=walk, frame_start=1, use_fps_scale=False)
scene = bpy.context.scene
for name, data in (("EmptyCurve", bpy.data.curves.new("EmptyCurve", "CURVE")),
                   ("Cube", bpy.data.meshes.new("Cube")), ("Prop", None)):
    scene.collection.objects.link(bpy.data.objects.new(name, data))
prop = bpy.data.objects["Prop"]
for frame, x in ((1, 0.0), (20, 2.0)):
    prop.location.x = x
    prop.keyframe_insert("location", frame=frame)
bpy.ops.wm.save_as_mainfile(filepath=path)
"""


@pytest.fixture(scope="module")
def odd_scene(tmp_path_factory):
    """A .blend of the walk (frames 1 to 20) with a curve object without
    splines ('EmptyCurve'), a mesh ('Cube') and a keyed empty ('Prop')."""
    folder = tmp_path_factory.mktemp("odd")
    walk, path = trimmed_walk(folder, frames=20), folder / "odd.blend"
    command = [sys.executable, "-c", ODD_SCENE, str(walk), str(path)]
    subprocess.run(command, check=True, capture_output=True, timeout=300)
    return path


# -- 1: an output that is a link (to a process's stdout, to a FIFO) -------------------


@pytest.mark.parametrize("target", ["stdout", "fifo", "file"])
def test_an_output_that_is_a_link_is_refused_and_left_a_link(tmp_path, walk, target):
    """/dev/stdout with stdout a file resolves to a regular file: the rename
    replaced the link itself (as root, the system's /dev/stdout)."""
    link = tmp_path / "r.json"
    if target == "stdout":
        link.symlink_to("/proc/self/fd/1")
    elif target == "fifo":
        os.mkfifo(tmp_path / "pipe")
        link.symlink_to(tmp_path / "pipe")
    else:
        (tmp_path / "real.json").write_text("{}")
        link.symlink_to(tmp_path / "real.json")
    log = tmp_path / "log.txt"
    log.touch()
    before = files_in(tmp_path)
    with open(log, "w") as stdout:  # stdout a regular file, as `> log.txt` makes it
        result = subprocess.run(
            [sys.executable, str(BATCH), walk, *map(str, SHORT), "-o", tmp_path / "o.blend"]
            + ["--report", str(link)],
            stdout=stdout,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            timeout=600,
        )
    result.stdout = log.read_text()
    line = one_line_bad_input(result)
    assert "is a link" in line and "--report" in line, line
    assert files_in(tmp_path) == before
    assert link.is_symlink()


def test_an_output_in_proc_is_refused(tmp_path, walk):
    line = one_line_bad_input(
        batch(walk, *SHORT, "-o", tmp_path / "o.blend", "--report", "/proc/self/fd/1")
    )
    assert "not a real folder" in line, line
    assert files_in(tmp_path) == ["walk.bvh"]


def test_the_rename_never_replaces_a_link_put_there_during_the_run(tmp_path):
    """The check at the rename itself: a link put in an output's place after
    the outputs were checked is a failure, the link kept."""
    spacewarp_batch = batch_module()
    (tmp_path / "o.json").write_text("old")
    files = spacewarp_batch.OutputSet({"report": tmp_path / "o.json"})
    Path(files.temporary("report")).write_text("new")
    (tmp_path / "o.json").unlink()
    (tmp_path / "o.json").symlink_to("/proc/self/fd/1")
    with pytest.raises(spacewarp_batch.OutputsMoved, match="became a link"):
        files.commit()
    files.discard()
    assert (tmp_path / "o.json").is_symlink()
    assert files_in(tmp_path) == ["o.json"]


# -- 2, 12, 13a: a curve without splines, a mesh as --lattice, no armature ------------


def test_a_curve_without_splines_has_no_length(tmp_path, odd_scene):
    result = batch(odd_scene, "-o", tmp_path / "o.blend", "--follow", "EmptyCurve")
    line = one_line_bad_input(result)
    assert "--follow" in line and "the path has no length" in line, line
    assert files_in(tmp_path) == []


def test_a_curve_without_splines_in_curve_points(odd_scene):
    import bpy

    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.scene.lattice.paths import curve_points

    bpy.ops.wm.open_mainfile(filepath=str(odd_scene), load_ui=False)
    with pytest.raises(InputError, match="has no splines: the path has no length"):
        curve_points(bpy.data.objects["EmptyCurve"])


def test_a_mesh_as_lattice_is_called_a_mesh(tmp_path, odd_scene):
    line = one_line_bad_input(batch(odd_scene, "-o", tmp_path / "o.blend", "--lattice", "Cube"))
    assert "'Cube' is a mesh, not a lattice" in line, line


def test_no_armature_prints_no_empty_feet_line(tmp_path, odd_scene):
    result = batch(odd_scene, "-o", tmp_path / "o.blend", *SHORT[:2], "--controls", "Prop")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "feet planted: \n" not in result.stdout + "\n"
    assert "spacewarp_batch: no armature: feet not planted" in result.stdout.splitlines()


# -- 5: a preset's huge offset --------------------------------------------------------


def test_a_huge_offset_is_refused_naming_the_field(tmp_path, walk):
    preset = json.loads(PRESET.read_text())
    preset["offsets"][1][1][1][0] = 1e300
    path = tmp_path / "huge.json"
    path.write_text(json.dumps(preset))
    result = batch(walk, "--preset", path, "--frames", "2:20", "-o", tmp_path / "o.blend")
    line = one_line_bad_input(result)
    assert "--preset:" in line and "'offsets'" in line and "box sizes" in line, line
    assert "RuntimeWarning" not in result.stderr
    assert files_in(tmp_path) == ["huge.json", "walk.bvh"]


def test_kernel_preset_offset_bound():
    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.kernel.preset import MAX_OFFSET, Preset

    data = json.loads(PRESET.read_text())
    data["offsets"][0][0][0][2] = MAX_OFFSET * 2
    with pytest.raises(InputError, match=r"'offsets'.*beyond"):
        Preset.from_dict(data)
    data["offsets"][0][0][0][2] = MAX_OFFSET / 2  # far, but within the bound
    Preset.from_dict(data)


# -- 6: a jobs option spelled two ways ------------------------------------------------


def test_a_jobs_option_spelled_two_ways_is_refused(tmp_path, walk):
    job = {"input": str(walk), "output": "o.blend", "preset": str(PRESET)}
    job |= {"pin-tolerance": 0.1, "pin_tolerance": 0.2}
    line = one_line_bad_input(batch("--jobs", write_jobs(tmp_path, [job])))
    assert "'pin-tolerance'" in line and "'pin_tolerance'" in line and "job 1" in line, line
    assert files_in(tmp_path) == ["jobs.json", "walk.bvh"]


# -- 10: broken BVH rows --------------------------------------------------------------


def _broken_walk(folder: Path, kind: str) -> tuple[Path, int]:
    """The walk trimmed to 20 frames with row 5 of its motion (or its root's
    name) broken, and the broken line's number."""
    path = trimmed_walk(folder, frames=20)
    lines = path.read_bytes().split(b"\n")
    at = next(i for i, line in enumerate(lines) if line.startswith(b"Frame Time")) + 5
    if kind == "short":
        lines[at] = b" ".join(lines[at].split()[:-3])
    elif kind == "long":
        lines[at] += b" 1.0 2.0"
    elif kind == "latin1":
        root = next(i for i, line in enumerate(lines) if line.startswith(b"ROOT"))
        lines[root] = lines[root].replace(b"Hips", b"H\xefps")
        at = root
    path.write_bytes(b"\n".join(lines))
    return path, at + 1


@pytest.mark.parametrize(
    ("kind", "said"),
    [("short", "motion values; the hierarchy's CHANNELS add up to 96"),
     ("long", "motion values; the hierarchy's CHANNELS add up to 96"),
     ("latin1", "is not UTF-8 text")],
)  # fmt: skip
def test_a_broken_bvh_row_is_named_by_its_line(tmp_path, kind, said):
    path, line_number = _broken_walk(tmp_path, kind)
    line = one_line_bad_input(batch(path, *SHORT, "-o", tmp_path / "o.blend"))
    assert f"line {line_number}" in line and said in line, line
    assert files_in(tmp_path) == ["walk.bvh"]


def test_the_shipped_clip_passes_the_row_check():
    batch_module()._check_bvh(WALK)  # BadInput if not


# -- 11: argparse's own errors in one line --------------------------------------------


@pytest.mark.parametrize(
    "extra",
    [["--variations", "2.5"], ["--lattice", "Lattice"], ["--no-such-option"]],
)
def test_argparse_errors_are_one_line(tmp_path, walk, extra):
    result = batch(walk, "--preset", PRESET, "-o", tmp_path / "o.blend", *extra)
    line = one_line_bad_input(result)
    assert result.stderr.strip() == line, result.stderr
    assert "usage:" not in result.stderr
    assert files_in(tmp_path) == ["walk.bvh"]


def test_help_still_prints_the_usage():
    result = batch("--help")
    assert result.returncode == 0 and "usage:" in result.stdout
