"""Spacewarp batch: warp clips headless, for pipelines, crowds and render farms.

Run either way, with the same options and results:

    blender --background INPUT.blend --python scripts/spacewarp_batch.py -- [options]
    python scripts/spacewarp_batch.py INPUT [options]          # with the bpy wheel

INPUT is a .blend (opened with Python script auto-execution off), or a .bvh or
.fbx clip imported with Blender's bundled importers. Exit status: 0 on success,
2 on bad input (the reason on stderr), 1 on failure. Outputs are written to
temporary names and renamed only when everything succeeded: never a partial file.

Many clips: ``--jobs JOBS.json`` (a list of {"input": ..., "output": ..., other
options by their long names}) runs each job as its own command line in a worker
process (``--workers N``); ``--print-jobs`` prints those command lines for a
render farm instead.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2
INPUT_KINDS = (".blend", ".bvh", ".fbx")


class BadInput(Exception):
    """Input the batch refuses, with the reason: exit status 2, nothing written."""


# -- command line ------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="spacewarp_batch.py",
        description="Warp the motion of a clip's controls through a lattice and bake it.",
    )
    p.add_argument("input", nargs="?", help="INPUT .blend, .bvh or .fbx (with blender: optional)")
    p.add_argument("-o", "--output", help="OUT.blend to write (required; never the input)")
    p.add_argument(
        "--controls",
        action="append",
        default=[],
        metavar="SPEC",
        help="a control to warp: ARMATURE:BONE_GLOB, ARMATURE:@BONE_COLLECTION or OBJECT; "
        "repeatable (default: every animated armature's bones that move in world space, "
        "the animated bones with no animated ancestor)",
    )
    source = p.add_mutually_exclusive_group()
    source.add_argument(
        "--lattice", help="an existing Spacewarp or plain lattice object in the file"
    )
    source.add_argument("--preset", help="a warp preset PRESET.json to apply")
    p.add_argument(
        "--interpolation",
        choices=("BEZIER", "LINEAR", "CARDINAL", "CATMULL_ROM", "BSPLINE"),
        help="interpolation of a lattice built here (default: the preset's, else BEZIER)",
    )
    p.add_argument("--frames", metavar="START:END", help="frame range (default: the scene's)")
    p.add_argument("--bake", choices=("keep-keys", "all-frames"), default="keep-keys")
    p.add_argument("--location-tolerance", type=float, default=0.001, help="scene units")
    p.add_argument("--rotation-tolerance", type=float, default=0.1, help="degrees")
    p.add_argument("--report", help="REPORT.json to write")
    p.add_argument("--plot", help="PLOT.png to write (needs matplotlib)")
    p.add_argument("--export-bvh", help="also export the warped armature as OUT.bvh")
    p.add_argument("--export-fbx", help="also export the scene as OUT.fbx")
    p.add_argument("--jobs", help="JOBS.json: many clips, each its own command line")
    p.add_argument("--workers", type=int, default=2, help="parallel jobs with --jobs")
    p.add_argument("--print-jobs", action="store_true", help="with --jobs: only print them")
    return p


def script_arguments(argv: list[str]) -> tuple[list[str], bool]:
    """The batch's own arguments, and whether Blender runs the script (its
    options come after ``--``)."""
    if "--" in argv:
        return argv[argv.index("--") + 1 :], True
    return argv[1:], False


def parse_frames(text: str | None):
    if text is None:
        return None
    try:
        start, end = (int(x) for x in text.split(":"))
    except ValueError:
        raise BadInput(f"--frames: expected START:END as whole numbers, got {text!r}") from None
    if end <= start:
        raise BadInput(f"--frames: the range must span at least two frames, got {text!r}")
    return start, end


def _writable(path: str, option: str) -> str:
    target = Path(path).resolve()
    folder = target.parent
    if not folder.is_dir():
        raise BadInput(f"{option}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise BadInput(f"{option}: cannot write in {folder}")
    if target.is_dir():
        raise BadInput(f"{option}: {target} is a folder")
    return str(target)


def validate(args, blender: bool) -> dict:
    """Everything checkable before Blender works: paths, options, the preset."""
    sys.path.insert(0, str(ROOT))
    from spacewarp_addon.kernel.preset import Preset, PresetError

    if args.input is None and not blender:
        raise BadInput("INPUT is required (a .blend, .bvh or .fbx)")
    source = None
    if args.input is not None:
        source = Path(args.input).resolve()
        if not source.is_file():
            raise BadInput(f"INPUT: no file {source}")
        if source.suffix.lower() not in INPUT_KINDS:
            raise BadInput(f"INPUT: expected {', '.join(INPUT_KINDS)}, got {source.name}")
    if not args.output:
        raise BadInput("-o/--output is required")
    outputs = {"output": _writable(args.output, "-o/--output")}
    if source is not None and Path(outputs["output"]) == source:
        raise BadInput("-o/--output: the input is never overwritten; choose another file")
    for option in ("report", "plot", "export_bvh", "export_fbx"):
        value = getattr(args, option)
        if value:
            outputs[option] = _writable(value, "--" + option.replace("_", "-"))
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise BadInput("--plot needs matplotlib (pip install matplotlib)") from None
    preset = None
    if args.preset:
        try:
            preset = Preset.from_json(Path(args.preset).read_text(encoding="utf-8"))
        except OSError as error:
            raise BadInput(f"--preset: {error}") from None
        except PresetError as error:
            raise BadInput(f"--preset: {error}") from None
    elif not args.lattice:
        raise BadInput("give the warp: --preset PRESET.json or --lattice NAME")
    for name in ("location_tolerance", "rotation_tolerance"):
        if not getattr(args, name) > 0:
            raise BadInput(f"--{name.replace('_', '-')}: expected a number > 0")
    return {
        "source": source,
        "outputs": outputs,
        "preset": preset,
        "frames": parse_frames(args.frames),
    }


# -- in Blender ------------------------------------------------------------------------


def _enable_addon():
    import addon_utils

    def fail(error):
        raise error

    sys.path.insert(0, str(ROOT))
    addon_utils.enable("spacewarp_addon", default_set=True, handle_error=fail)
    return sys.modules["spacewarp_addon"]


def load(source: Path | None):
    import bpy

    # No driver expression or text block of a file from elsewhere runs.
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    if source is None:
        return
    kind = source.suffix.lower()
    if kind == ".blend":
        bpy.ops.wm.open_mainfile(filepath=str(source), load_ui=False, use_scripts=False)
        return
    bpy.ops.wm.read_homefile(use_empty=True)
    if kind == ".bvh":
        result = bpy.ops.import_anim.bvh(filepath=str(source), update_scene_duration=True)
    else:
        result = bpy.ops.import_scene.fbx(filepath=str(source))
    if result != {"FINISHED"}:
        raise BadInput(f"INPUT: Blender could not import {source.name}")


def _animated_paths(ob) -> set[str]:
    from spacewarp_addon.scene.actions import channelbag

    bag = channelbag(ob, create=False) if ob.animation_data else None
    return {fc.data_path for fc in bag.fcurves} if bag else set()


def default_controls(scene):
    """Every animated armature's bones that move in world space: the animated
    bones with no animated ancestor (the root and IK controls)."""
    from spacewarp_addon.scene.controls import ControlRef

    refs = []
    for ob in scene.objects:
        if ob.type != "ARMATURE":
            continue
        paths = _animated_paths(ob)
        animated = {pb.name for pb in ob.pose.bones if any(f'"{pb.name}"' in p for p in paths)}
        for pb in ob.pose.bones:
            if pb.name in animated and not any(p.name in animated for p in pb.parent_recursive):
                refs.append(ControlRef(ob.name, pb.name))
    return refs


def resolve_controls(specs: list[str], scene):
    """Control specs to control records; an unknown one is bad input."""
    import bpy

    from spacewarp_addon.scene.controls import ControlRef

    if not specs:
        refs = default_controls(scene)
        if not refs:
            raise BadInput("--controls: the file has no animated armature; name the controls")
        return refs
    refs = []
    for spec in specs:
        name, _, pattern = spec.partition(":")
        ob = bpy.data.objects.get(name)
        if ob is None:
            raise BadInput(f"--controls {spec!r}: no object called '{name}'")
        if not pattern:
            refs.append(ControlRef(ob.name))
            continue
        if ob.type != "ARMATURE":
            raise BadInput(f"--controls {spec!r}: '{name}' is not an armature")
        if pattern.startswith("@"):
            collection = ob.data.collections_all.get(pattern[1:])
            if collection is None:
                raise BadInput(
                    f"--controls {spec!r}: '{name}' has no bone collection '{pattern[1:]}'"
                )
            bones = [b.name for b in collection.bones]
        else:
            bones = [b.name for b in ob.pose.bones if fnmatch.fnmatchcase(b.name, pattern)]
        if not bones:
            raise BadInput(f"--controls {spec!r}: no bone of '{name}' matches")
        refs.extend(ControlRef(ob.name, bone) for bone in bones)
    return list(dict.fromkeys(refs))


def clip_range(refs):
    """The frames the controls' actions span."""
    low, high = [], []
    for ob in {ref.object() for ref in refs}:
        adt = ob.animation_data
        if adt is not None and adt.action is not None:
            start, end = adt.action.frame_range
            low.append(start)
            high.append(end)
    return (min(low), max(high)) if low else None


def _lattice_object(name: str, refs, frames, context, options):
    import bpy

    from spacewarp_addon.scene.lattice_object import BLENDER_TO_KERNEL, SAMPLES_KEY
    from spacewarp_addon.scene.session import build_lattice

    ob = bpy.data.objects.get(name)
    if ob is None or ob.type != "LATTICE":
        raise BadInput(f"--lattice: no lattice object called '{name}'")
    if ob.spacewarp.is_warp and SAMPLES_KEY in ob:
        return ob
    # A plain lattice: capture the controls around it and use it as it is.
    kind = BLENDER_TO_KERNEL[ob.data.interpolation_type_u]
    built = build_lattice(context, refs, *frames, options.__class__(interpolation=kind))
    settings, source = built.spacewarp, built
    ob.spacewarp.is_warp = True
    for item in settings.controls:
        new = ob.spacewarp.controls.add()
        new.target, new.bone = item.target, item.bone
    ob.spacewarp.frame_start, ob.spacewarp.frame_end = settings.frame_start, settings.frame_end
    ob.spacewarp.interpolation = kind
    ob[SAMPLES_KEY] = source[SAMPLES_KEY]
    bpy.data.objects.remove(built)
    return ob


def per_control_warnings(context, lattice_ob, report) -> list[dict]:
    from spacewarp_addon.kernel import point_stretch
    from spacewarp_addon.scene.capture import SampleSet
    from spacewarp_addon.scene.lattice_object import SAMPLES_KEY, kernel_lattice
    from spacewarp_addon.ui.properties import stretch_thresholds

    samples = SampleSet.from_idprop(lattice_ob[SAMPLES_KEY])
    lattice = kernel_lattice(
        lattice_ob,
        context.evaluated_depsgraph_get(),
        interpolation=lattice_ob.spacewarp.interpolation,
    )
    positions = samples.world_matrices()[..., :3, 3]
    f, c = positions.shape[:2]
    stretch = point_stretch(lattice, positions.reshape(-1, 3), stretch_thresholds(context))
    outside = (lattice.outside_distance(positions.reshape(-1, 3)) > 0).reshape(f, c)
    frames = samples.frames.astype(int)
    warnings = []
    for j, ref in enumerate(samples.controls):
        for kind, mask in (
            ("stretch", stretch.stretched.reshape(f, c)[:, j]),
            ("shrink", stretch.shrunk.reshape(f, c)[:, j]),
            ("fold", stretch.folded.reshape(f, c)[:, j]),
            ("outside", outside[:, j]),
        ):
            if mask.any():
                warnings.append(
                    {"kind": kind, "control": ref.label, "frames": frames[mask].tolist()}
                )
    from spacewarp_addon.scene.footskate_data import footskate, footskate_warnings

    warnings.extend(footskate_warnings(footskate(context, lattice_ob)))
    for control in report.controls:
        for note in control.notes:
            kind = "constraint" if "constraint" in note else "locked"
            warnings.append({"kind": kind, "control": control.label, "note": note, "frames": []})
    return warnings


def plot(context, lattice_ob, path: str) -> None:
    """Top and side views: source and warped paths, the lattice cage, points by stretch."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spacewarp_addon.scene.overlay_data import warning_geometry
    from spacewarp_addon.ui.properties import overlay_colors, stretch_thresholds

    cells, paths, risks = warning_geometry(
        context, lattice_ob, stretch_thresholds(context), overlay_colors(context)
    )
    figure, axes = plt.subplots(1, 2, figsize=(12, 6))
    extent = np.ptp(paths.point_positions, axis=0)
    along = 0 if extent[0] >= extent[1] else 1  # the side view looks across the motion
    views = ((axes[0], (0, 1), "top (X, Y)"), (axes[1], (along, 2), f"side ({'XY'[along]}, Z)"))
    for axis, (a, b), title in views:
        segments = cells.line_positions.reshape(-1, 2, 3)
        for segment in segments:
            axis.plot(segment[:, a], segment[:, b], color=(0.6, 0.6, 0.6), lw=0.5)
        half = len(paths.line_positions) // 2
        source, warped = paths.line_positions[:half], paths.line_positions[half:]
        axis.scatter(source[:, a], source[:, b], s=2, color=(0.4, 0.4, 0.9), label="source")
        axis.scatter(warped[:, a], warped[:, b], s=4, c=paths.point_colors[:, :3], label="warped")
        if len(risks.point_positions):
            axis.scatter(
                risks.point_positions[:, a],
                risks.point_positions[:, b],
                s=12,
                marker="x",
                c=risks.point_colors[:, :3],
                label="foot-skate risk",
            )
        axis.set_title(title)
        axis.set_aspect("equal", adjustable="datalim")
        axis.legend(loc="best", fontsize=8)
    figure.suptitle(f"Spacewarp: {lattice_ob.name}")
    figure.tight_layout()
    figure.savefig(path, dpi=100, format="png")
    plt.close(figure)


def run(args, checked: dict, blender: bool) -> dict:
    """Load, warp, bake and write every output (temporary names, then renamed)."""
    import bpy

    timings = {}
    clock = time.perf_counter()

    def stage(name):
        nonlocal clock
        now = time.perf_counter()
        timings[name] = round(now - clock, 4)
        clock = now

    _enable_addon()
    source = checked["source"]
    if not (
        blender
        and source is not None
        and source.suffix.lower() == ".blend"
        and Path(bpy.data.filepath or "").resolve() == source
    ):
        load(source)
    stage("load")
    from spacewarp_addon.kernel.preset import PresetError
    from spacewarp_addon.scene.bake import BakeSettings
    from spacewarp_addon.scene.presets import apply_preset
    from spacewarp_addon.scene.session import LatticeOptions, SpacewarpError, bake, build_lattice

    context = bpy.context
    scene = context.scene
    refs = resolve_controls(args.controls, scene)
    span = clip_range(refs)
    frames = checked["frames"] or (scene.frame_start, scene.frame_end)
    if span is not None and (frames[0] < span[0] - 1e-6 or frames[1] > span[1] + 1e-6):
        raise BadInput(
            f"--frames {frames[0]}:{frames[1]}: outside the clip, which spans "
            f"{span[0]:g} to {span[1]:g}"
        )
    stage("controls")
    preset = checked["preset"]
    try:
        if preset is not None:
            options = LatticeOptions(
                preset.resolution,
                preset.padding,
                preset.orientation,
                args.interpolation or preset.interpolation,
            )
            lattice = build_lattice(context, refs, *frames, options)
            apply_preset(lattice, preset)
        else:
            lattice = _lattice_object(
                args.lattice,
                refs,
                frames,
                context,
                LatticeOptions(interpolation=args.interpolation or "BEZIER"),
            )
        stage("lattice")
        settings = BakeSettings(
            "KEEP_KEYS" if args.bake == "keep-keys" else "ALL_FRAMES",
            "REFINE",
            args.location_tolerance / (scene.unit_settings.scale_length or 1.0),
            args.rotation_tolerance,
        )
        report = bake(context, lattice, settings)
        stage("bake")
    except (SpacewarpError, PresetError) as error:
        raise BadInput(str(error)) from None

    outputs = checked["outputs"]
    written: list[tuple[str, str]] = []
    try:
        temporary = _temporary(outputs["output"])
        Path(temporary).unlink()  # else Blender keeps the empty file as a .blend1 backup
        bpy.ops.wm.save_as_mainfile(filepath=temporary, copy=True, compress=False)
        written.append((temporary, outputs["output"]))
        if "plot" in outputs:
            temporary = _temporary(outputs["plot"])
            plot(context, lattice, temporary)
            written.append((temporary, outputs["plot"]))
        if "export_bvh" in outputs:
            temporary = _temporary(outputs["export_bvh"])
            armature = next(r.object() for r in refs if r.object().type == "ARMATURE")
            context.view_layer.objects.active = armature
            bpy.ops.export_anim.bvh(filepath=temporary, frame_start=frames[0], frame_end=frames[1])
            written.append((temporary, outputs["export_bvh"]))
        if "export_fbx" in outputs:
            temporary = _temporary(outputs["export_fbx"])
            bpy.ops.export_scene.fbx(filepath=temporary, bake_anim=True)
            written.append((temporary, outputs["export_fbx"]))
        stage("write")
        document = {
            "input": str(source) if source else bpy.data.filepath,
            "output": outputs["output"],
            "settings": {
                "controls": [r.label for r in refs],
                "frames": list(frames),
                "lattice": lattice.name,
                "preset": args.preset,
                "interpolation": lattice.spacewarp.interpolation,
                "bake": args.bake,
                "location_tolerance": args.location_tolerance,
                "rotation_tolerance": args.rotation_tolerance,
            },
            "controls": [
                {
                    "name": c.label,
                    "keys_before": c.keys_before,
                    "keys_after": c.keys_after,
                    "fell_back": c.fell_back,
                    "max_location_error": c.max_position_error,
                    "max_rotation_error": c.max_rotation_error,
                }
                for c in report.controls
            ],
            "warnings": per_control_warnings(context, lattice, report),
            "timings": timings,
        }
        if "report" in outputs:
            temporary = _temporary(outputs["report"])
            Path(temporary).write_text(json.dumps(document, indent=1), encoding="utf-8")
            written.append((temporary, outputs["report"]))
        for temporary, final in written:
            os.replace(temporary, final)
    except Exception:
        for temporary, _ in written:
            Path(temporary).unlink(missing_ok=True)
        raise
    return document


def _temporary(final: str) -> str:
    folder = str(Path(final).parent)
    handle, path = tempfile.mkstemp(prefix=".spacewarp-", suffix=Path(final).suffix, dir=folder)
    os.close(handle)
    return path


# -- many jobs -------------------------------------------------------------------------


def job_commands(jobs_file: str) -> list[list[str]]:
    """Each job of JOBS.json as a self-contained command line."""
    try:
        jobs = json.loads(Path(jobs_file).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise BadInput(f"--jobs: {error}") from None
    if not isinstance(jobs, list) or not jobs:
        raise BadInput("--jobs: expected a non-empty list of jobs")
    commands = []
    for i, job in enumerate(jobs):
        if not isinstance(job, dict) or "input" not in job or "output" not in job:
            raise BadInput(f"--jobs: job {i} needs at least 'input' and 'output'")
        command = [sys.executable, str(Path(__file__).resolve()), str(job["input"])]
        for key, value in job.items():
            if key == "input":
                continue
            flag = "--" + key.replace("_", "-")
            for item in value if isinstance(value, list) else [value]:
                command += [flag, str(item)]
        commands.append(command)
    return commands


def run_jobs(args) -> int:
    commands = job_commands(args.jobs)
    if args.print_jobs:
        for command in commands:
            print(shlex.join(command))
        return EXIT_OK
    with ThreadPoolExecutor(max_workers=max(1, args.workers)) as pool:
        results = list(
            pool.map(lambda c: subprocess.run(c, capture_output=True, text=True), commands)
        )
    status = EXIT_OK
    for command, result in zip(commands, results, strict=True):
        print(f"[{result.returncode}] {shlex.join(command)}")
        if result.returncode != EXIT_OK:
            sys.stderr.write(result.stderr)
            status = max(
                status, EXIT_FAILURE if result.returncode == EXIT_FAILURE else result.returncode
            )
    return status


def main(argv=None) -> int:
    arguments, blender = script_arguments(sys.argv if argv is None else argv)
    args = parser().parse_args(arguments)
    try:
        if args.jobs:
            return run_jobs(args)
        checked = validate(args, blender)
        document = run(args, checked, blender)
    except BadInput as error:
        print(f"spacewarp_batch: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as error:
        import traceback

        traceback.print_exc()
        print(f"spacewarp_batch: failed: {error}", file=sys.stderr)
        return EXIT_FAILURE
    print(f"spacewarp_batch: wrote {document['output']}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
