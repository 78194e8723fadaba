"""Spacewarp's key reduction against Blender's Graph Editor Decimate, side by side.

For each real mocap clip in ``shared/data/bvh`` (imported with Blender's bundled
BVH importer, a key on every frame of every channel), Blender's Decimate runs in
its "Allowed Change" mode with ``--margin``, headless in a Graph Editor area.
Its real error is then measured on the evaluated curves at every frame and
quarter frame (its margin is a distance in the frame/value plane, not a bound on
the value error). Spacewarp's simplify then runs on a second copy of each curve
with that real error as its tolerance, curve by curve, so it never gets a looser
bound than Decimate reached. Printed per clip: keys before, keys kept by each,
the largest real error of each, the turning points each adds (curve by curve,
at every quarter frame, a turn counted where the curve comes back by more than
2% of that curve's bound, or float32's resolution where that is more: those of
the result beyond those of the source), how
many fewer keys Spacewarp keeps, and its time per 1,000 input keys.

Usage: .venv/bin/python scripts/bench_simplify.py [--margin 0.01] [--clips N] [--frames F]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import bpy

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the turning points the tests count

from turns import turning_points

from spacewarp_addon.scene.bake.simplify import sample_frames, simplify_fcurve
from spacewarp_addon.scene.blender.actions import channelbag, key_values, sample

# The shared motion library beside the checkout (or beside the worktrees' folder).
DATA = next(
    (p / "shared" / "data" / "bvh" for p in ROOT.parents if (p / "shared" / "data").is_dir()),
    ROOT.parent / "shared" / "data" / "bvh",
)
#: A turn counts where a curve comes back by more than this share of its bound.
TURN_BAND = 0.02


def added_turns(fcurves, references, bounds) -> int:
    """Turning points the curves have beyond their sources', summed over curves."""
    added = 0
    for fc, (frames, targets), bound in zip(fcurves, references, bounds, strict=True):
        # Not below what float32 keys resolve (a curve Decimate leaves exact).
        band = max(TURN_BAND * bound, 1e-6 * max(1.0, float(np.abs(targets).max())))
        added += max(0, turning_points(sample(fc, frames), band) - turning_points(targets, band))
    return added


def graph_editor():
    window = bpy.context.window_manager.windows[0]
    area = max(window.screen.areas, key=lambda a: a.width * a.height)
    area.type = "GRAPH_EDITOR"
    region = next(r for r in area.regions if r.type == "WINDOW")
    # "Only Show Selected" would hide the channels of unselected bones.
    area.spaces.active.dopesheet.show_only_selected = False
    return window, area, region


def import_clip(path: Path, frames: int | None):
    bpy.ops.wm.read_homefile(use_empty=False)
    for ob in list(bpy.data.objects):
        bpy.data.objects.remove(ob)
    bpy.ops.import_anim.bvh(filepath=str(path))
    rig = bpy.context.active_object
    bag = channelbag(rig, create=False)
    if frames:
        for fc in bag.fcurves:
            keys = key_values(fc)
            drop = [i for i, (f, _) in enumerate(keys) if f > frames]
            for i in reversed(drop):
                fc.keyframe_points.remove(fc.keyframe_points[i], fast=True)
            fc.update()
    return rig, bag


def measure(fcurves, references):
    total_keys, worst = 0, 0.0
    errors = []
    for fc, (frames, targets) in zip(fcurves, references, strict=True):
        error = float(np.abs(sample(fc, frames) - targets).max())
        errors.append(error)
        worst = max(worst, error)
        total_keys += len(fc.keyframe_points)
    return total_keys, worst, errors


def run_clip(path: Path, margin: float, frames: int | None):
    rig, bag = import_clip(path, frames)
    originals = [fc for fc in bag.fcurves if len(fc.keyframe_points) > 2]
    references = []
    for fc in originals:
        keys = key_values(fc)
        f = sample_frames(keys[0, 0], keys[-1, 0])
        references.append((f, sample(fc, f)))
    keys_before = sum(len(fc.keyframe_points) for fc in originals)
    # Decimate works on a copy of the action, so both methods start equal.
    ours_action = rig.animation_data.action.copy()
    window, area, region = graph_editor()
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    for fc in bag.fcurves:
        fc.select = True
    with bpy.context.temp_override(window=window, area=area, region=region):
        bpy.ops.graph.decimate(mode="ERROR", remove_error_margin=margin)
    decimate_keys, decimate_error, errors = measure(originals, references)
    decimate_turns = added_turns(originals, references, errors)

    rig.animation_data.action = ours_action
    rig.animation_data.action_slot = ours_action.slots[0]
    ours_bag = channelbag(rig, create=False)
    ours = [ours_bag.fcurves.find(fc.data_path, index=fc.array_index) for fc in originals]
    start = time.perf_counter()
    for fc, tolerance in zip(ours, errors, strict=True):
        simplify_fcurve(fc, max(tolerance, 1e-7))
    seconds = time.perf_counter() - start
    ours_keys, ours_error, ours_errors = measure(ours, references)
    ours_turns = added_turns(ours, references, errors)
    # Curves where Spacewarp ends above Decimate's real error (float32 key storage).
    over = sum(o > d * (1 + 1e-3) + 1e-6 for o, d in zip(ours_errors, errors, strict=True))
    keys = (keys_before, decimate_keys, ours_keys)
    return keys, (decimate_error, ours_error), (decimate_turns, ours_turns), seconds, over


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--margin", type=float, default=0.01)
    parser.add_argument("--clips", type=int, default=None, help="only the first N clips")
    parser.add_argument("--frames", type=int, default=None, help="trim clips to F frames")
    parser.add_argument("--data", type=Path, default=DATA, help="folder of .bvh clips")
    parser.add_argument("--only", nargs="+", default=None, help="clips whose names hold one")
    args = parser.parse_args(argv)
    clips = sorted(args.data.glob("*.bvh"))[: args.clips]
    if args.only:
        clips = [c for c in clips if any(word in c.stem for word in args.only)]
    if not clips:
        raise SystemExit(f"bench_simplify: no .bvh clip in {args.data}")
    print(
        f"Decimate 'Allowed Change' margin {args.margin}; errors on every frame and quarter frame"
    )
    header = (
        f"{'clip':34} {'keys':>7} | {'Decimate':>8} {'max err':>9} {'turns+':>6} | "
        f"{'Spacewarp':>9} {'max err':>9} {'turns+':>6} | {'fewer':>6} | {'ms/1k keys':>10}"
    )
    print(header)
    print("-" * len(header))
    totals = np.zeros(6)
    worst = [0.0, 0.0]
    curves_over = 0
    for clip in clips:
        keys, errors, turns, seconds, over = run_clip(clip, args.margin, args.frames)
        before, dk, ok = keys
        totals += [before, dk, ok, *turns, seconds]
        curves_over += over
        worst = [max(worst[0], errors[0]), max(worst[1], errors[1])]
        print(
            f"{clip.stem:34} {before:>7} | {dk:>8} {errors[0]:>9.2e} {turns[0]:>6} | "
            f"{ok:>9} {errors[1]:>9.2e} {turns[1]:>6} | {1 - ok / dk:>6.1%} | "
            f"{seconds / before * 1e6:>10.1f}"
        )
    before, dk, ok, dt, ot, seconds = totals
    print("-" * len(header))
    print(
        f"{'total':34} {int(before):>7} | {int(dk):>8} {worst[0]:>9.2e} {int(dt):>6} | "
        f"{int(ok):>9} {worst[1]:>9.2e} {int(ot):>6} | {1 - ok / dk:>6.1%} | "
        f"{seconds / before * 1e6:>10.1f}"
    )
    print(f"curves where Spacewarp's error exceeds Decimate's: {curves_over}")
    print("turns+: turning points added to the source's (a turn: back by 2% of the curve's bound)")


if __name__ == "__main__":
    main()
