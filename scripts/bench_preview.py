"""Timings of the live preview's own update path, measured headless, side by side
with a plain ``frame_set`` of the same scene as reference.

Scene: Rigify's basic human with every one of its control bones warped (the
bones an animator can select: not ORG-, DEF-, MCH- or VIS_) over 250 frames.
Measured, after a lattice edit: the update of the current frame (warp, channels,
setting them, and the rig's evaluation that shows them), and of the whole range
(what scrubbing then reads); and a ``frame_set`` of the scene with the preview
off. Each figure is the median of ``--repeat`` edits.

With ``--against REV`` the package as it was at git revision REV is timed
beside the working tree's in the same process, edit for edit (the same
scene, alternating), so a change is measured without the machine's noise:
each side's preview is refreshed directly (its handlers are not installed).

Usage: .venv/bin/python scripts/bench_preview.py [--frames 250] [--repeat 15] [--against REV]
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="spacewarp-bench-"))

import bpy

import addon_utils
import numpy as np
from scenes import rigify_basic_human
from timing import median_time

from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, warp_options, write_points
from spacewarp_addon.scene.preview import live as preview_state
from spacewarp_addon.scene.solve.warp import warp_targets

SKIP = ("ORG-", "DEF-", "MCH-", "VIS_")


def build(frames: int):
    rig = rigify_basic_human(bpy, frames)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="POSE")
    rng = np.random.default_rng(0)
    for f in range(1, frames + 1, 25):
        for name in ("torso", "foot_ik.L", "foot_ik.R", "hand_ik.L", "hand_ik.R"):
            pb = rig.pose.bones[name]
            pb.location = rng.normal(scale=0.1, size=3)
            pb.keyframe_insert("location", frame=f)
    bpy.ops.object.mode_set(mode="OBJECT")
    controls = [pb.name for pb in rig.pose.bones if not pb.name.startswith(SKIP)]
    bpy.ops.spacewarp.build_lattice(controls=";".join(f"rig:{n}" for n in controls))
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    return rig, lattice, controls


def random_edits(lattice, seed: int):
    """An ``edit()`` that moves every point of ``lattice`` at random, by up to a
    fifth of a cell from its rest place, as an animator's drag would."""
    rest = kernel_lattice(lattice)
    rng = np.random.default_rng(seed)
    cell = (rest.box_size / 3).min()

    def edit():
        write_points(
            lattice, rest.with_displacements(rng.uniform(-0.2, 0.2, rest.points.shape) * cell)
        )

    return edit


def package_at(revision: str):
    """The ``spacewarp_addon`` package as it was at git ``revision``, imported
    under another name (its imports are relative) from a temporary folder."""
    archive = subprocess.run(
        ["git", "archive", revision, "spacewarp_addon"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout
    folder = Path(tempfile.mkdtemp(prefix="spacewarp-against-"))
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    (folder / "spacewarp_addon").rename(folder / "spacewarp_against")
    sys.path.insert(0, str(folder))
    try:
        return importlib.import_module("spacewarp_against.scene.preview.live")
    except ModuleNotFoundError:  # a revision from before scene/ had subpackages
        return importlib.import_module("spacewarp_against.scene.preview")


def side_by_side(lattice, revision: str, repeat: int) -> None:
    """Median ms of an edit shown at the current frame and over the whole
    range, by this tree's preview and by ``revision``'s, alternating."""
    context = bpy.context
    edit = random_edits(lattice, 2)
    previews = {"this tree": preview_state.Preview(lattice)}
    previews[revision] = package_at(revision).Preview(lattice)
    for whole in (False, True):
        times = {name: [] for name in previews}

        def edit_and_show(p, whole=whole):
            edit()
            context.view_layer.update()
            p.refresh(context, whole_range=whole)
            p.apply(context)
            context.view_layer.update()

        for p in previews.values():
            edit_and_show(p)
        for _ in range(repeat):
            for name, p in previews.items():
                start = time.perf_counter()
                edit_and_show(p)
                times[name].append(time.perf_counter() - start)
        medians = {name: float(np.median(t)) * 1e3 for name, t in times.items()}
        label = "whole range  " if whole else "current frame"
        ours, theirs = medians["this tree"], medians[revision]
        print(
            f"  side by side, {label}: this tree {ours:7.2f} ms, {revision} {theirs:7.2f} ms "
            f"({theirs / ours:.2f}x)"
        )
    for p in previews.values():
        p.restore(context)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=250)
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--against", metavar="REV", help="a git revision to time side by side")
    args = parser.parse_args(argv)
    addon_utils.enable("spacewarp_addon", default_set=True)
    rig, lattice, controls = build(args.frames)
    context = bpy.context
    scene = context.scene
    scene.frame_set(args.frames // 2)
    reference = median_time(lambda: scene.frame_set(args.frames // 2), args.repeat)
    edit = random_edits(lattice, 1)

    # Blender's own share of an update: the edit evaluated with the preview
    # off, and the rig evaluated again as after the preview sets its channels.
    def edit_only():
        edit()
        context.view_layer.update()
        context.view_layer.update()

    def rig_again():
        rig.update_tag(refresh={"DATA"})
        context.view_layer.update()

    blender_edit = median_time(edit_only, args.repeat)
    blender_rig = median_time(rig_again, args.repeat)
    lattice.spacewarp.preview = True

    # As in use: the preview's own handlers react to the edit and the frame change.
    def current_frame():
        edit()
        context.view_layer.update()  # depsgraph handler: warp the current frame, set it
        context.view_layer.update()  # the rig shows it

    def whole_range():
        edit()
        scene.frame_set(scene.frame_current)  # frame handler: the whole range, then set
        context.view_layer.update()

    current_frame()
    whole_range()
    current = median_time(current_frame, args.repeat)
    full = median_time(whole_range, args.repeat)
    # The part of the current frame's update that turns 76 warped world matrices
    # into channels, through the rig's hierarchy.
    running = preview_state.running[lattice.name]
    index = running.frame_index(scene.frame_current)
    warped = kernel_lattice(
        lattice, context.evaluated_depsgraph_get(), **warp_options(lattice.spacewarp)
    )
    targets, _, _ = warp_targets([warped], running.world[index : index + 1], running.keep_axis)
    solve = median_time(lambda: running.solver.solve(targets, [index], achieved=False), args.repeat)
    lattice.spacewarp.preview = False
    print(
        f"Rigify basic human, {len(controls)} controls warped, {args.frames} frames "
        f"({len(controls) * args.frames} samples)"
    )
    print(f"  plain frame_set of the scene (reference): {reference * 1e3:7.2f} ms")
    print(f"  preview, lattice edit -> current frame:    {current * 1e3:7.2f} ms (goal 8 ms)")
    print(f"  preview, lattice edit -> whole range:      {full * 1e3:7.2f} ms (goal 60 ms)")
    print(f"  of the current frame's update, the channel solve: {solve * 1e3:7.2f} ms")
    print(
        f"  Blender's own share: the edit with the preview off {blender_edit * 1e3:.2f} ms, "
        f"the rig evaluated again {blender_rig * 1e3:.2f} ms"
    )
    print(f"  ratios to frame_set: {current / reference:.1f}x and {full / reference:.1f}x")
    if args.against:
        side_by_side(lattice, args.against, args.repeat)


if __name__ == "__main__":
    main()
