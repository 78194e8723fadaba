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
