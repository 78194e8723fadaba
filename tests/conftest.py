"""Shared fixtures. Kernel tests need only NumPy; scene tests run in real Blender
(the bpy wheel), all in this one process, with a throwaway user profile."""

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# Blender reads its user profile when bpy is first imported: point it at a
# throwaway folder so tests never touch (or depend on) a real one.
_PROFILE = None
if "BLENDER_USER_RESOURCES" not in os.environ:
    _PROFILE = os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="spacewarp-profile-")

#: The add-on's module name when loaded as an extension from the test repo.
ADDON_MODULE = "bl_ext.spacewarp_dev.spacewarp"


def _raise(error):
    raise error


@pytest.fixture(scope="session")
def addon(tmp_path_factory):
    """Spacewarp enabled under its real extension name (``bl_ext.spacewarp_dev.spacewarp``),
    from a local extension repository that links to the working tree. This
    catches absolute self-imports and hard-coded package names."""
    import bpy

    import addon_utils

    repo_dir = tmp_path_factory.mktemp("extensions")
    (repo_dir / "spacewarp").symlink_to(ROOT / "spacewarp_addon", target_is_directory=True)
    repos = bpy.context.preferences.extensions.repos
    repo = repos.new(
        name="Spacewarp dev", module="spacewarp_dev", custom_directory=str(repo_dir), source="USER"
    )
    module = addon_utils.enable(ADDON_MODULE, default_set=True, handle_error=_raise)
    assert module is not None
    yield module
    addon_utils.disable(ADDON_MODULE, default_set=True, handle_error=_raise)
    repos.remove(repo)


@pytest.fixture
def empty_scene(addon):
    """A fresh empty file with the add-on enabled; returns its scene."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


def _saved_scene(tmp_path_factory, make, name):
    """Build a scene once per test session and save it; tests reopen the file."""
    import bpy

    path = str(tmp_path_factory.mktemp(name) / f"{name}.blend")
    make(bpy, path)
    return path


def _reopen(path):
    import bpy

    bpy.ops.wm.open_mainfile(filepath=path)
    return bpy.data.objects["rig"]


def _rigify_scene(name: str, maker: str, doc: str):
    """A session-scoped fixture that builds a Rigify scene once (``scenes.<maker>``)
    and a per-test one that reopens it and returns the rig."""

    @pytest.fixture(scope="session")
    def saved(addon, tmp_path_factory):
        import scenes

        return _saved_scene(tmp_path_factory, getattr(scenes, maker), name)

    @pytest.fixture
    def reopened(request):
        return _reopen(request.getfixturevalue(f"rigify_{name}_file"))

    reopened.__doc__ = doc
    return saved, reopened


rigify_walk_file, rigify_walk = _rigify_scene(
    "walk", "make_rigify_walk", "Rigify's basic human with a keyed walk (scenes.make_rigify_walk)."
)
rigify_steps_file, rigify_steps = _rigify_scene(
    "steps", "make_rigify_steps", "Rigify's basic human with planted IK feet (make_rigify_steps)."
)
rigify_cycle_file, rigify_cycle = _rigify_scene(
    "cycle", "make_rigify_cycle", "Rigify's basic human, hand-keyed cycle (make_rigify_cycle)."
)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """End the test process at once once pytest is done: Blender 4.5's module
    can deadlock in its static destructors at interpreter exit (a file-closing
    thread it waits for). pytest has printed its summary; its exit status is
    kept."""
    if _PROFILE is not None:
        shutil.rmtree(_PROFILE, ignore_errors=True)
    if "bpy" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(getattr(config, "spacewarp_exit_status", 0))


def pytest_sessionfinish(session, exitstatus):
    session.config.spacewarp_exit_status = int(exitstatus)


# -- shared by the tests that run the batch command or draw panels --------------------------

BATCH = ROOT / "scripts" / "spacewarp_batch.py"
#: The batch command with test hooks (failures, stalls) around its steps.
WITH = ROOT / "tests" / "blender_jobs" / "batch_with.py"
DATA = ROOT / "tests" / "data"
WALK = DATA / "cmu_12_03_walk.bvh"
KICK = DATA / "cmu_10_01_soccer_kick.bvh"
PRESET = ROOT / "demo" / "curve_walk.json"


def batch(*args, script=BATCH, timeout=600, **options):
    """The batch command (``script``) run as a pipeline runs it: its own process,
    no standard input, output captured as text."""
    import subprocess

    return subprocess.run(
        [sys.executable, str(script), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
        **options,
    )


def walk_baked_to_fbx(folder, *options):
    """The walk's frames 2 to 24 baked by the batch with the demo preset and
    ``options``, saved to ``folder``/walk.blend with ``--export-fbx``
    ``folder``/walk.fbx, which must succeed; the .blend opened. Returns its
    armature and the FBX's path."""
    import bpy

    out, exported = Path(folder) / "walk.blend", Path(folder) / "walk.fbx"
    args = [WALK, "--preset", PRESET, "--frames", "2:24", *options, "-o", out]
    result = batch(*args, "--export-fbx", exported)
    assert result.returncode == 0, result.stderr[-3000:]
    bpy.ops.wm.open_mainfile(filepath=str(out), load_ui=False, use_scripts=False)
    return next(ob for ob in bpy.data.objects if ob.type == "ARMATURE"), exported


def reported_batch(report, *args, **options) -> dict:
    """The batch command run with ``--report report``, which must succeed: the
    report it wrote, read back."""
    import json

    result = batch(*args, "--report", report, **options)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(Path(report).read_text())


def start_batch(*args, script=BATCH, **options):
    """The batch command (``script``) started as a pipeline starts it: its own
    process, no standard input, output piped as text. Returns the Popen."""
    import subprocess

    return subprocess.Popen(
        [sys.executable, str(script), *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        **options,
    )


def write_jobs(folder, jobs) -> Path:
    """``jobs`` (a list of job dicts) written to ``folder``/jobs.json; its path."""
    import json

    path = Path(folder) / "jobs.json"
    path.write_text(json.dumps(jobs))
    return path


def lines_until_stalled(process) -> list[str]:
    """The lines a ``stall-commit`` run prints up to its ``STALLED`` (the
    summary, the feet; at most 5, "" where the output ended first)."""
    lines = [process.stdout.readline().strip()]
    while lines[-1] not in ("STALLED", "") and len(lines) < 5:
        lines.append(process.stdout.readline().strip())
    return lines


def one_line_bad_input(result) -> str:
    """The one ``spacewarp_batch:`` line of a run refused as bad input (exit 2,
    no traceback)."""
    assert result.returncode == 2, result.stdout + result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("spacewarp_batch:")]
    assert len(lines) == 1, result.stderr[-2000:]
    return lines[0]


def files_in(folder) -> list[str]:
    """The names in ``folder``, sorted."""
    return sorted(p.name for p in Path(folder).iterdir())


class RecordingLayout:
    """Stands in for UILayout (which only Blender's UI can create) and records calls."""

    def __init__(self, calls):
        self.calls = calls

    def column(self, **_):
        return self

    def row(self, **_):
        return self

    def box(self, **_):
        return self

    def split(self, **_):
        return self

    def separator(self, **_):
        pass

    def label(self, text="", **_):
        self.calls.append(("label", text))

    def prop(self, _data, name, **_):
        self.calls.append(("prop", name))

    def operator(self, idname, text=None, **_):
        self.calls.append(("operator", idname))
        if text is not None:
            self.calls.append(("label", text))
        return type("Properties", (), {})()

    def template_list(self, list_type, _list_id, data, name, _active_data, _active, **_):
        self.calls.append(("list", list_type, name, len(getattr(data, name))))


class PanelRecorder:
    """A stand-in for a Panel whose ``layout`` records what ``draw`` asks for."""

    def __init__(self):
        self.calls = []
        self.layout = RecordingLayout(self.calls)


#: The farm template, and the openjd command that checks and runs it.
TEMPLATE = ROOT / "scripts" / "openjd" / "spacewarp-batch.yaml"
OPENJD = shutil.which("openjd", path=str(Path(sys.executable).parent)) or shutil.which("openjd")
needs_openjd = pytest.mark.skipif(
    OPENJD is None, reason="the openjd command (package openjd-cli) is not installed"
)

#: The batch command with hooks that send signals or swap folders at chosen steps.
HOSTILE = ROOT / "tests" / "blender_jobs" / "batch_hostile.py"
#: A short batch run: enough frames for a real warp and bake, done in seconds.
SHORT = ("--preset", PRESET, "--frames", "2:20")


@pytest.fixture
def walk(tmp_path):
    """A copy of the walk clip in the test's folder (``walk.bvh``)."""
    path = tmp_path / "walk.bvh"
    shutil.copy(WALK, path)
    return path


@pytest.fixture
def clip(walk):
    """A copy of the walk clip in the test's folder, and its bytes."""
    return walk, walk.read_bytes()


def batch_module():
    """The batch command's module (``scripts/spacewarp_batch.py``), imported."""
    if str(ROOT / "scripts") not in sys.path:
        sys.path.insert(0, str(ROOT / "scripts"))
    import spacewarp_batch

    return spacewarp_batch


def processes_with(marker) -> str:
    """The ids of the running processes whose command line holds ``marker``
    (``pgrep -f``), one a line; "" for none."""
    import subprocess

    return subprocess.run(["pgrep", "-f", str(marker)], capture_output=True, text=True).stdout


def trimmed_walk(tmp_path, frames=20, frame_time=None, value=None, name="walk.bvh"):
    """The walk trimmed to ``frames`` frames, with another Frame Time or one
    motion value replaced when asked."""
    lines = WALK.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("Frame Time"))
    motion = lines[at + 1 : at + 1 + frames]
    if value is not None:
        numbers = motion[-1].split()
        numbers[0] = value
        motion[-1] = " ".join(numbers)
    time = lines[at] if frame_time is None else f"Frame Time: {frame_time}"
    text = [*lines[: at - 1], f"Frames: {frames}", time, *motion]
    path = tmp_path / name
    path.write_text("\n".join(text) + "\n")
    return path


@pytest.fixture
def counted(monkeypatch):
    """The frames a capture steps (``set_frame`` calls), as a list."""
    from spacewarp_addon.scene.capture import samples

    calls = []
    original = samples.set_frame

    def counting(scene, frame):
        calls.append(frame)
        original(scene, frame)

    monkeypatch.setattr(samples, "set_frame", counting)
    return calls
