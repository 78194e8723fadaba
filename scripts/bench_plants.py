"""Feet planted through a warp: how much feet slide during the source's contacts,
the root's lowering and what it costs, on the mocap clips of the shared motion
library and on a Rigify walk with IK feet under an animated lattice.

Every clip of the library, each per warp beside the same bake with plants off
(measured in the same run): the mean slide of each foot (units per frame, and
as a ratio to the source's own slide and to plants off) over the frames of its
contacts, and the contacts kept on the plain warp; bone lengths and knee
continuity of the solved legs; the share of frames where the root is within 2%
of the character's height of its warp (plants off); the bake's CPU time
against the same lattice's bake with plants off, the two taking turns (the
medians of 5: a busy machine slows both alike). Clips recorded Z up are
imported Z up.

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
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "scripts"))
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="spacewarp-bench-"))

import bpy

import addon_utils
import numpy as np

from spacewarp_addon.kernel.preset import Preset
from spacewarp_addon.scene.bake.curves import BakeSettings
from spacewarp_addon.scene.blender.controls import ControlRef, default_controls
from spacewarp_addon.scene.capture.samples import capture
from spacewarp_addon.scene.feet.plants import plant_setup_of, stored_contacts
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points
from spacewarp_addon.scene.lattice.presets import apply_preset
from spacewarp_addon.scene.session import LatticeOptions, bake, build_lattice, warp_of

#: The shared motion library, beside the repository (or beside its worktrees' folder).
LIBRARY = next(
    (
        folder / "shared" / "data" / "bvh"
        for folder in (ROOT.parent, ROOT.parent.parent)
        if (folder / "shared" / "data" / "bvh").is_dir()
    ),
    ROOT.parent / "shared" / "data" / "bvh",
)
#: Clips recorded Z up (FAIR, MakeHuman): imported Z up, as a user seeing them
#: lie down would (read Y up they have no ground, and no feet are found).
Z_UP = ("ad_fair1_", "mh_")
#: Bakes timed per figure (the median).
REPEAT = 5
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


def _bake(lattice) -> float:
    """CPU seconds of an all-frames bake (each bake starts from the source)."""
    start = time.process_time()
    bake(bpy.context, lattice, BakeSettings("ALL_FRAMES", "REFINE"))
    return time.process_time() - start


def _paired_cost(lattice, repeat=REPEAT) -> tuple[float, float, float]:
    """Median CPU seconds of the lattice's bake with plants on and off, and
    their ratio, the two bakes taking turns (a busy machine slows both alike);
    the last bake has plants on."""
    settings = lattice.spacewarp
    on, off = [], []
    for _ in range(repeat):
        for plants, times in ((False, off), (True, on)):
            settings.plants = plants
            times.append(_bake(lattice))
    return float(np.median(on)), float(np.median(off)), float(np.median(on) / np.median(off))


def _run(path: Path, frames: int, warp: str, plants: bool):
    """One bake: (lattice, frame range, setup, source and baked (F, C, 4, 4) of
    each leg's thigh, shin and foot then the roots, and with plants the cost
    (``_paired_cost``; None without))."""
    bpy.ops.wm.read_homefile(use_empty=True)
    up = "Z" if path.name.startswith(Z_UP) else "Y"
    bpy.ops.import_anim.bvh(
        filepath=str(path),
        update_scene_duration=True,
        update_scene_fps=True,
        axis_up=up,
        axis_forward="Y" if up == "Z" else "-Z",
    )
    scene = bpy.context.scene
    start = scene.frame_start + 1  # CMU clips start on a T-pose
    end = min(scene.frame_end, start + frames - 1)
    scene.frame_set(start)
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
    ] + [ControlRef(leg.armature, leg.root) for leg in setup.legs if leg.root]
    frame_range = range(start, end + 1)
    source = capture(bpy.context, refs, frame_range).world_matrices() if refs else None
    seconds = None
    if plants:
        seconds = _paired_cost(lattice)
    else:
        _bake(lattice)
    baked = capture(bpy.context, refs, frame_range).world_matrices() if refs else None
    return lattice, frame_range, setup, source, baked, seconds


def _leg_figures(i, leg, mask, source, baked, plain):
    """One leg's figures over its contacts (``mask`` (F,)): a line, the slide
    against the source's and against plants off, the worst bone length error
    (share) and knee jump beyond the source's (degrees)."""
    foot = 3 * i + 2
    own = _speed(source[:, foot, :3, 3])[mask].mean()
    got = _speed(baked[:, foot, :3, 3])[mask].mean()
    without = _speed(plain[:, foot, :3, 3])[mask].mean()
    line = (
        f"{mask.mean():4.0%} of frames in contact; slide per frame: source {own:.4g}, plants "
        f"off {without:.4g} ({without / own:.2f}x), planted {got:.4g} ({got / own:.2f}x)"
    )
    joints = [baked[:, 3 * i + k, :3, 3] for k in range(3)]
    sources = [source[:, 3 * i + k, :3, 3] for k in range(3)]
    worst_length = 0.0
    for k in range(2):
        length = np.linalg.norm(joints[k + 1] - joints[k], axis=1)
        expected = np.linalg.norm(sources[k + 1] - sources[k], axis=1)
        worst_length = max(worst_length, float(np.abs(length - expected).max() / expected.mean()))
    jumps = np.abs(np.diff(_knee(*joints))) - np.abs(np.diff(_knee(*sources)))
    return line, got / own, got / without, worst_length, float(jumps.max())


def clip_figures(path: Path, frames: int, warp: str, totals: dict) -> str:
    lattice, frame_range, setup, source, baked, (seconds, plain_seconds, cost) = _run(
        path, frames, warp, True
    )
    if not setup.legs:
        why = "; ".join(setup.missing.values()) or "no legs"
        return f"{path.name:34s} {warp:7s} no feet found: {why}"
    contacts = stored_contacts(lattice.spacewarp)
    warped = warp_of(bpy.context, lattice)  # the feet's own warped targets, the plants
    plants = warped.plants
    height = setup.heights[setup.legs[0].armature]
    _, _, _, _, plain, _ = _run(path, frames, warp, False)
    lines, ratios, against_off = [], [], []
    worst_length = worst_jump = 0.0
    for i, leg in enumerate(setup.legs):
        mask = _mask(contacts, leg.label, frame_range)
        if not mask.any():
            lines.append(f"    {leg.foot:12s} no contact in these frames")
            continue
        line, ratio, off, length, jump = _leg_figures(i, leg, mask, source, baked, plain)
        kept = len(plants.kept_plain.get(leg.label, []))
        count = len([c for c in contacts if c.foot == leg.label])
        lines.append(f"    {leg.foot:12s} {count} contacts ({kept} kept on the plain warp); {line}")
        ratios.append(ratio)
        against_off.append(off)
        worst_length, worst_jump = max(worst_length, length), max(worst_jump, jump)
    # The root against its own warp (the bake with plants off).
    roots = 3 * len(setup.legs)
    near = np.ones(len(frame_range), dtype=bool)
    if baked.shape[1] > roots:
        gap = np.linalg.norm(baked[:, roots:, :3, 3] - plain[:, roots:, :3, 3], axis=2)
        near = (gap <= 0.02 * height).all(axis=1)
    totals["slide"].extend(ratios)
    totals["off"].extend(against_off)
    totals["root"].append(float(near.mean()))
    totals["cost"].append(cost)
    slide = f"{max(ratios):.2f}x" if ratios else "-"
    head = (
        f"{path.name:34s} {warp:7s} slide at most {slide} the source's "
        f"({max(against_off, default=0):.2f}x plants off); root within 2% of the height of "
        f"its warp on {near.mean():4.0%} of frames; bone lengths within {worst_length:.1e}; "
        f"knee jump beyond the source's {max(worst_jump, 0):.2f} deg; bake {seconds:.2f} s vs "
        f"{plain_seconds:.2f} s CPU without plants ({cost:.2f}x)"
    )
    return "\n".join([head, *lines])


def rigify_figures() -> str:
    from scenes import make_rigify_steps

    folder = tempfile.mkdtemp(prefix="spacewarp-bench-")
    path = str(Path(folder) / "steps.blend")
    addon_utils.enable("rigify", default_set=True)
    make_rigify_steps(bpy, path)
    bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    scene = bpy.context.scene
    rig = bpy.data.objects["rig"]
    names = ("torso", "foot_ik.L", "foot_ik.R", "hand_ik.L", "hand_ik.R")
    refs = [ControlRef(rig.name, n) for n in names]
    lattice = build_lattice(bpy.context, refs, scene.frame_start, scene.frame_end, LatticeOptions())
    data = lattice.data
    for frame, shift in ((scene.frame_start, 0.0), (scene.frame_end, 0.4)):
        for i, point in enumerate(data.points):
            point.co_deform = (point.co[0] + shift / lattice.scale[0], *point.co[1:])
            data.keyframe_insert(f"points[{i}].co_deform", frame=frame)
    feet = refs[1:3]
    frame_range = range(scene.frame_start, scene.frame_end + 1)
    source = capture(bpy.context, feet, frame_range).world_matrices()[..., :3, 3]
    still = [_speed(source[:, i]) < 1e-6 for i in range(2)]
    slides = {}
    for plants in (False, True):
        lattice.spacewarp.plants = plants
        _bake(lattice)
        baked = capture(bpy.context, feet, frame_range).world_matrices()[..., :3, 3]
        steps = [_speed(baked[:, i])[m] * 1000 for i, m in enumerate(still)]
        slides[plants] = (max(s.mean() for s in steps), max(s.max() for s in steps))
    on, off, cost = _paired_cost(lattice)
    return (
        f"Rigify walk, IK feet, lattice points drifting 0.4 m over {len(frame_range)} frames: "
        f"slide where the source foot stands still (mm per frame, mean/max) "
        f"{slides[False][0]:.2f}/{slides[False][1]:.2f} plants off, "
        f"{slides[True][0]:.3f}/{slides[True][1]:.3f} planted (goal 0.2/0.5); bake "
        f"{on:.2f} s vs {off:.2f} s CPU ({cost:.2f}x)"
    ), cost


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clips", nargs="*", type=Path)
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args(argv)
    addon_utils.enable("spacewarp_addon", default_set=True)
    clips = args.clips or sorted(LIBRARY.glob("*.bvh"))
    if not clips:
        parser.error(f"no clip given and none in {LIBRARY}")
    print("Goals: slide at most 1.1x the source's and never more than plants off; the root")
    print("within 2% of the height of its warp on 90% of frames; bone lengths to 1e-6; no")
    print("knee jump the source has not; cost 1.5x.")
    totals = {"slide": [], "off": [], "root": [], "cost": []}
    for clip in clips:
        warps = ("stretch", "bend", "curve") if clip.name == DEMO_CLIP else ("stretch", "bend")
        for warp in warps:
            print(clip_figures(clip, args.frames, warp, totals), flush=True)
    line, cost = rigify_figures()
    print(line)
    totals["cost"].append(cost)
    if totals["slide"]:
        print(
            f"All clips: slide {min(totals['slide']):.2f}x to {max(totals['slide']):.2f}x the "
            f"source's ({max(totals['off']):.2f}x plants off at most); root within 2% on "
            f"{min(totals['root']):.0%} of frames at least; cost {min(totals['cost']):.2f}x to "
            f"{max(totals['cost']):.2f}x"
        )
    os._exit(0)  # Blender 4.5's module can hang at exit


if __name__ == "__main__":
    main()
