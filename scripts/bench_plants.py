"""Feet planted through a warp: how much feet slide during the source's contacts,
the root's lowering and what it costs, on the mocap clips of the shared motion
library and on a Rigify walk with IK feet under an animated lattice.

Per clip and warp, beside the same bake with plants off (measured in the same
run): the mean slide of each foot (units per frame, and as a ratio to the
source's own slide) over the frames of its contacts; bone lengths and knee
continuity of the solved legs; the share of frames where the root keeps its
exact warp and its largest lowering (share of the character's height); the
feet's distance from their warped targets out of contacts where the leg
reaches; the bake's time (median of 5) against the bake without plants.

Warps: a 1.15x stretch along the travel (the stretch warning's default), a bend
of the path in the ground plane (its ends 15% of its length aside), and on the
Quick start's clip the demo preset ``demo/curve_walk.json``.

Usage: .venv/bin/python scripts/bench_plants.py [--frames 300] [CLIP.bvh ...]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "scripts"))
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="spacewarp-bench-"))

import bpy

import addon_utils
import numpy as np
from timing import median_time

from spacewarp_addon.kernel.preset import Preset
from spacewarp_addon.scene.bake import BakeSettings
from spacewarp_addon.scene.capture import capture
from spacewarp_addon.scene.controls import ControlRef, default_controls
from spacewarp_addon.scene.feet import character_height
from spacewarp_addon.scene.lattice_object import kernel_lattice, write_points
from spacewarp_addon.scene.plants import plant_setup_of, stored_contacts
from spacewarp_addon.scene.presets import apply_preset
from spacewarp_addon.scene.session import LatticeOptions, bake, build_lattice, warp_of

LIBRARY = ROOT.parent / "shared" / "data" / "bvh"
CLIPS = (
    "cmu_12_03_walk.bvh",
    "cmu_02_02_walk_daz.bvh",
    "cmu_131_01_start_walk_stop.bvh",
    "cmu_131_03_start_hop_stop.bvh",
    "cmu_10_01_soccer_kick.bvh",
    "ad_fair1_zombie.bvh",
)
PRESET = ROOT / "demo" / "curve_walk.json"
DEMO_CLIP = "cmu_12_03_walk.bvh"  # what the README's Quick start warps with the preset


def _stretch(lattice, factor=1.15):
    """The lattice 1.15x longer along the travel (its longest ground axis)."""
    rest = kernel_lattice(lattice)
    grid = rest.rest_points
    axis = int(np.argmax(rest.box_size[:2]))
    centre = grid.reshape(-1, 3).mean(axis=0)
    moved = grid.copy()
    moved[..., axis] = centre[axis] + (grid[..., axis] - centre[axis]) * factor
    write_points(lattice, rest.with_displacements(moved - grid))


def _bend(lattice, share=0.15):
    """The path bent in the ground plane: points moved sideways by a parabola
    along the travel, its ends ``share`` of the travel's length aside."""
    rest = kernel_lattice(lattice)
    grid = rest.rest_points
    along = int(np.argmax(rest.box_size[:2]))
    side = 1 - along
    low, length = grid[..., along].min(), np.ptp(grid[..., along])
    t = (grid[..., along] - low) / length
    moved = grid.copy()
    moved[..., side] += share * length * (2.0 * t - 1.0) ** 2
    write_points(lattice, rest.with_displacements(moved - grid))


def _speed(positions):
    return np.linalg.norm(np.gradient(positions, axis=0), axis=1)


def _mask(contacts, foot, frames):
    mask = np.zeros(len(frames), dtype=bool)
    for c in contacts:
        if c.foot == foot:
            mask[max(c.start - frames[0], 0) : c.end - frames[0] + 1] = True
    return mask


def _knee(hip, knee, ankle):
    a, b = hip - knee, ankle - knee
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _median_bake(lattice, repeat=5) -> float:
    """Median seconds of an all-frames bake (each bake starts from the source)."""
    return median_time(
        lambda: bake(bpy.context, lattice, BakeSettings("ALL_FRAMES", "REFINE")), repeat
    )


def _run(path: Path, frames: int, warp: str, plants: bool):
    """One bake: (lattice, frame range, leg refs, source and baked (F, C, 4, 4), seconds)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(path), update_scene_duration=True, update_scene_fps=True)
    scene = bpy.context.scene
    start = scene.frame_start + 1  # CMU clips start on a T-pose
    end = min(scene.frame_end, start + frames - 1)
    preset = Preset.from_json(PRESET.read_text()) if warp == "curve" else None
    options = LatticeOptions(
        resolution=preset.resolution if preset else (3, 3, 3),
        interpolation=preset.interpolation if preset else "BEZIER",
        plants=plants,
    )
    lattice = build_lattice(bpy.context, default_controls(scene), start, end, options)
    if preset:
        apply_preset(lattice, preset)
    elif warp == "bend":
        _bend(lattice)
    else:
        _stretch(lattice)
    setup = plant_setup_of(lattice)
    refs = [
        ControlRef(leg.armature, bone)
        for leg in setup.legs
        for bone in (leg.thigh, leg.shin, leg.foot)
    ]
    frame_range = range(start, end + 1)
    source = capture(bpy.context, refs, frame_range).world_matrices() if refs else None
    seconds = _median_bake(lattice)
    baked = capture(bpy.context, refs, frame_range).world_matrices() if refs else None
    return lattice, frame_range, setup, source, baked, seconds


def clip_figures(path: Path, frames: int, warp: str) -> str:
    lattice, frame_range, setup, source, baked, seconds = _run(path, frames, warp, True)
    if not setup.legs:
        return f"{path.name:34s} {warp:7s} no legs found"
    contacts = stored_contacts(lattice.spacewarp)
    warped = warp_of(bpy.context, lattice)  # the feet's own warped targets, the plants
    plants = warped.plants
    rig = bpy.data.objects[setup.legs[0].armature]
    height = character_height(rig)
    _, _, _, _, plain, plain_seconds = _run(path, frames, warp, False)
    lines = []
    worst_length = worst_jump = worst_target = 0.0
    for i, leg in enumerate(setup.legs):
        mask = _mask(contacts, leg.label, frame_range)
        foot = 3 * i + 2
        own = _speed(source[:, foot, :3, 3])[mask].mean()
        got = _speed(baked[:, foot, :3, 3])[mask].mean()
        without = _speed(plain[:, foot, :3, 3])[mask].mean()
        lines.append(
            f"    {leg.foot:12s} contacts {mask.mean():4.0%} of frames; slide per frame: "
            f"source {own:.4g}, plants off {without:.4g} ({without / own:.2f}x), "
            f"planted {got:.4g} ({got / own:.2f}x)"
        )
        joints = [baked[:, 3 * i + k, :3, 3] for k in range(3)]
        sources = [source[:, 3 * i + k, :3, 3] for k in range(3)]
        for k in range(2):
            length = np.linalg.norm(joints[k + 1] - joints[k], axis=1)
            expected = np.linalg.norm(sources[k + 1] - sources[k], axis=1)
            worst_length = max(
                worst_length, float(np.abs(length - expected).max() / expected.mean())
            )
        jumps = np.abs(np.diff(_knee(*joints)))
        source_jumps = np.abs(np.diff(_knee(*sources)))
        worst_jump = max(worst_jump, float((jumps - source_jumps).max()))
        column = [r.label for r in warped.samples.controls].index(leg.label)
        target = warped.controls[column].target[:, :3, 3]
        reached = ~np.isin(np.asarray(frame_range), plants.out_of_reach.get(leg.label, []))
        free = ~mask & reached
        # The heel's own warped target out of contacts (lowering moves the root only).
        miss = np.linalg.norm(baked[:, foot, :3, 3] - target, axis=1)[free]
        worst_target = max(worst_target, float(miss.max()) if len(miss) else 0.0)
    root = next(iter(plants.max_lowering), None)
    lowered = len(plants.lowered.get(root, [])) / len(frame_range) if root else 0.0
    lowest = plants.max_lowering.get(root, 0.0) / height if root else 0.0
    head = (
        f"{path.name:34s} {warp:7s} root exact on {1 - lowered:4.0%} of frames, lowered at "
        f"most {lowest:.2%} of the height; bone lengths within {worst_length:.1e}; knee jump "
        f"beyond the source's {max(worst_jump, 0):.2f} deg; feet from their targets out of "
        f"contacts {worst_target:.2g} units; bake {seconds:.2f} s vs {plain_seconds:.2f} s "
        f"without plants ({seconds / plain_seconds:.2f}x)"
    )
    return "\n".join([head, *lines])


def rigify_figures() -> str:
    from scenes import make_rigify_steps

    folder = tempfile.mkdtemp(prefix="spacewarp-bench-")
    path = str(Path(folder) / "steps.blend")
    addon_utils.enable("rigify", default_set=True)
    make_rigify_steps(bpy, path)
    slides, times = {}, {}
    for plants in (False, True):
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
        scene = bpy.context.scene
        rig = bpy.data.objects["rig"]
        names = ("torso", "foot_ik.L", "foot_ik.R", "hand_ik.L", "hand_ik.R")
        refs = [ControlRef(rig.name, n) for n in names]
        lattice = build_lattice(
            bpy.context, refs, scene.frame_start, scene.frame_end, LatticeOptions(plants=plants)
        )
        data = lattice.data
        for frame, shift in ((scene.frame_start, 0.0), (scene.frame_end, 0.4)):
            for i, point in enumerate(data.points):
                point.co_deform = (point.co[0] + shift / lattice.scale[0], *point.co[1:])
                data.keyframe_insert(f"points[{i}].co_deform", frame=frame)
        feet = refs[1:3]
        frame_range = range(scene.frame_start, scene.frame_end + 1)
        source = capture(bpy.context, feet, frame_range).world_matrices()[..., :3, 3]
        times[plants] = _median_bake(lattice)
        baked = capture(bpy.context, feet, frame_range).world_matrices()[..., :3, 3]
        still = [_speed(source[:, i]) < 1e-6 for i in range(2)]
        slides[plants] = [float(_speed(baked[:, i])[m].mean()) * 1000 for i, m in enumerate(still)]
    return (
        f"Rigify walk, IK feet, lattice points drifting 0.4 m over {len(frame_range)} frames: "
        f"slide where the source foot stands still (mm per frame) L/R "
        f"{slides[False][0]:.2f}/{slides[False][1]:.2f} plants off, "
        f"{slides[True][0]:.3f}/{slides[True][1]:.3f} planted (goal under 0.5); bake "
        f"{times[True]:.2f} s vs {times[False]:.2f} s ({times[True] / times[False]:.2f}x)"
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clips", nargs="*", type=Path)
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args(argv)
    addon_utils.enable("spacewarp_addon", default_set=True)
    clips = args.clips or [LIBRARY / name for name in CLIPS]
    print("Goals: slide at most 1.1x the source's; root exact on 90% of frames, else within")
    print("2% of the height; bone lengths to 1e-6; no knee jump the source has not; cost 1.5x.")
    for clip in clips:
        warps = ("stretch", "bend", "curve") if clip.name == DEMO_CLIP else ("stretch", "bend")
        for warp in warps:
            print(clip_figures(clip, args.frames, warp), flush=True)
    print(rigify_figures())
    os._exit(0)  # Blender 4.5's module can hang at exit


if __name__ == "__main__":
    main()
