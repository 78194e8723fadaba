"""Build dist/spacewarp-<version>.zip with Blender's own extension builder.

Blender's builder wants ``__init__.py`` at the archive root, while this
repository keeps the manifest at the top and the code in ``spacewarp_addon/``.
So the package's contents, the manifest and the licence are staged in a
temporary folder and built from there; the zip is then checked with Blender's
own validator. Both are ``blender --command extension build|validate``, whose
code ships inside the bpy wheel (``addons_core/bl_pkg/cli/blender_ext.py``).

Usage: .venv/bin/python scripts/build_extension.py [--output-dir DIR]
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "spacewarp_addon"
STAGED_FILES = ("blender_manifest.toml", "LICENSE")


def blender_scripts_dir() -> Path:
    """The wheel's ``bpy/<version>/scripts`` folder, found without importing bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise SystemExit("the bpy wheel is not installed: run scripts/run_tests.sh once")
    found = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli"))
    if not found:
        raise SystemExit(f"Blender's extension CLI not found under {Path(spec.origin).parent}")
    return found[-1].parents[2]


def blender_extension_command(*args: str) -> None:
    scripts = blender_scripts_dir()
    cli = scripts / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    tags = scripts / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    command = [sys.executable, str(cli), *args, f"--valid-tags={tags}"]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        sys.stderr.write(result.stdout + result.stderr)
        raise SystemExit(f"Blender's extension {args[0]} failed (exit {result.returncode})")


def stage(into: Path) -> None:
    shutil.copytree(
        PACKAGE, into, dirs_exist_ok=True, ignore=shutil.ignore_patterns("__pycache__", "*.pyc")
    )
    for name in STAGED_FILES:
        shutil.copy2(ROOT / name, into / name)


def build(output_dir: Path) -> Path:
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    output_dir.mkdir(parents=True, exist_ok=True)
    archive = output_dir / f"{manifest['id']}-{manifest['version']}.zip"
    with tempfile.TemporaryDirectory(prefix="spacewarp-stage-") as tmp:
        staged = Path(tmp) / manifest["id"]
        stage(staged)
        if archive.exists():
            archive.unlink()
        blender_extension_command(
            "build", "--source-dir", str(staged), "--output-filepath", str(archive)
        )
    blender_extension_command("validate", str(archive))
    return archive


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", type=Path, default=ROOT / "dist")
    args = parser.parse_args(argv)
    print(build(args.output_dir.resolve()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
