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


@pytest.fixture(scope="session")
def rigify_walk_file(addon, tmp_path_factory):
    from scenes import make_rigify_walk

    return _saved_scene(tmp_path_factory, make_rigify_walk, "walk")


@pytest.fixture
def rigify_walk(rigify_walk_file):
    """Rigify's basic human with a keyed walk (see scenes.make_rigify_walk)."""
    return _reopen(rigify_walk_file)


@pytest.fixture(scope="session")
def rigify_steps_file(addon, tmp_path_factory):
    from scenes import make_rigify_steps

    return _saved_scene(tmp_path_factory, make_rigify_steps, "steps")


@pytest.fixture
def rigify_steps(rigify_steps_file):
    """Rigify's basic human walking with planted IK feet (see scenes.make_rigify_steps)."""
    return _reopen(rigify_steps_file)


@pytest.fixture(scope="session")
def rigify_cycle_file(addon, tmp_path_factory):
    from scenes import make_rigify_cycle

    return _saved_scene(tmp_path_factory, make_rigify_cycle, "cycle")


@pytest.fixture
def rigify_cycle(rigify_cycle_file):
    """Rigify's basic human with a hand-keyed walk cycle (see scenes.make_rigify_cycle)."""
    return _reopen(rigify_cycle_file)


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
