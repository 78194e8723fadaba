"""Pins and paths: solve times and the follow-path goals.

Kernel figures (NumPy only): 1, 10 and 100 pins on a 4x4x4 and an 8x8x8
lattice, and a follow-path solve (the lattice bent along a quarter turn, then
its path pins solved as corrections) on 4x16x4, each beside the textbook solve
of the same pins (the full KKT system by least squares) timed in the same run.
Pins are random points inside the box moved by up to a tenth of a cell (an
animator's correction). Goals: 10 pins on 4x4x4 under 5 ms; the follow-path
solve on 4x16x4 under 50 ms. Each figure is the median of ``--repeat`` solves.

Scene figures (``--walks``, needs the bpy wheel): every walk in
/work/shared/data/bvh/ that travels, and Rigify's basic human with a keyed
walk, each laid along three paths by the Follow Path of a lattice built around
its root (as Build does): a quarter turn of the walk's own length (the first
half of the clip), an S-curve of that length (the same half), and a half turn
of the same radius, twice the length (the whole clip). Goals per run: the root
off the path by at most 5% of the path's length on average beyond its own
sway, its end within 10%, its heading turned as the path's within 20 degrees
(a quarter turn: 70 to 110), feet sliding at most 1.1x the source while
planted (their mean step between consecutive frames both in a contact).

Usage: .venv/bin/python scripts/bench_pins.py [--repeat 20] [--walks]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import median_time

from spacewarp_addon.kernel import Lattice
from spacewarp_addon.kernel.paths import PathMap, Travel, bend_lattice, travel_lattice
from spacewarp_addon.kernel.pins import (
    RIDGE,
    SMOOTH,
    Pins,
    grid_laplacian,
    solve_pins,
    weight_rows,
)

TOLERANCE = 1e-4
BVH = Path("/work/shared/data/bvh")
#: Clips whose root travels: the walks (a clip whose root goes less than a
#: metre is not one to lay along a path).
WALKS = ("cmu_12_03_walk", "cmu_02_02_walk_daz", "cmu_131_01_start_walk_stop",
         "mh_walk1", "mh_zombieWalk1")  # fmt: skip


def kkt(lattice: Lattice, pins: Pins) -> np.ndarray:
    """The same problem's KKT system solved by least squares (the reference)."""
    rows = weight_rows(lattice, pins.points)
    count = rows.shape[1]
    metric = RIDGE * np.eye(count) + SMOOTH * grid_laplacian(lattice.resolution)
    system = np.block([[metric, rows.T], [rows, np.zeros((len(rows), len(rows)))]])
    rhs = np.concatenate([np.zeros((count, 3)), pins.targets - pins.points])
    return np.linalg.lstsq(system, rhs, rcond=None)[0][:count]


def quarter_turn(start, forward, length, points=40, sign=1.0, angle=np.pi / 2):
    """(points, 3) an arc of ``angle`` and ``length`` from ``start`` (3,) heading
    ``forward`` (3,, horizontal), turning left (``sign`` 1) or right."""
    side = np.cross([0.0, 0.0, 1.0], forward) * sign
    radius = length / angle
    a = np.linspace(0.0, angle, points)
    return start + radius * (np.sin(a)[:, None] * forward + (1 - np.cos(a))[:, None] * side)


def s_curve(start, forward, length, points=40, angle=np.pi / 3):
    """(2 points - 1, 3) a left arc of ``angle`` then a right one, ``length`` in all."""
    first = quarter_turn(start, forward, length / 2, points, 1.0, angle)
    heading = first[-1] - first[-2]
    heading = heading / np.linalg.norm(heading)
    second = quarter_turn(first[-1], heading, length / 2, points, -1.0, angle)
    return np.concatenate([first, second[1:]])


def kernel_table(repeat: int) -> None:
    rng = np.random.default_rng(0)
    print("pins  lattice  solve (ms)  KKT lstsq (ms)  ratio  met  largest miss  first share")
    for resolution in ((4, 4, 4), (8, 8, 8)):
        lattice = Lattice.from_box([0.0, 0.0, 1.0], [2.0, 2.0, 2.0], resolution=resolution)
        cell = 2.0 / (resolution[0] - 1)
        solve_pins(lattice, Pins(np.zeros((1, 3)), np.zeros((1, 3)), np.ones(1)))  # warm caches
        for count in (1, 10, 100):
            points = rng.uniform(-0.9, 0.9, size=(count, 3)) + [0.0, 0.0, 1.0]
            targets = points + rng.uniform(-0.1, 0.1, size=points.shape) * cell
            pins = Pins(points, targets, np.ones(count))
            ours = median_time(lambda p=pins, lat=lattice: solve_pins(lat, p), repeat)
            reference = median_time(lambda p=pins, lat=lattice: kkt(lat, p), repeat)
            solution = solve_pins(lattice, pins)
            met = int((solution.residuals <= TOLERANCE).sum())
            print(
                f"{count:4d}  {'x'.join(map(str, resolution)):7s}  {ours * 1e3:10.2f}  "
                f"{reference * 1e3:14.2f}  {reference / ours:5.1f}  {met:3d}  "
                f"{solution.residuals.max():12.2e}  {solution.damping:6.0%}"
            )
    print("goal: 10 pins on 4x4x4 under 5 ms, every satisfiable pin within 1e-4")


def follow_solve(source: np.ndarray, path: np.ndarray, resolution=(4, 16, 4)):
    """The kernel of Follow Path: the lattice along the travel bent along the
    path, then the path pins (every few frames) solved as corrections."""
    path_map = PathMap.of(Travel.of(source), path)
    rest = travel_lattice(path_map.travel, source, resolution)
    bent = bend_lattice(rest, path_map)
    chosen = np.linspace(0, len(source) - 1, resolution[1] // 2 + 1).astype(int)
    targets = bent.path_map.apply(source[chosen])
    pins = Pins(source[chosen], targets, np.ones(len(chosen)))
    return solve_pins(bent.lattice, pins), pins


def follow_table(repeat: int) -> None:
    frames = np.arange(300)
    source = np.stack(
        [0.1 * np.sin(frames / 8), frames / 100.0, 1.0 + 0.02 * np.sin(frames / 4)], 1
    )
    path = quarter_turn(source[0] * [1, 1, 0], np.array([0.0, 1.0, 0.0]), 3.0)
    solution, pins = follow_solve(source, path)
    ours = median_time(lambda: follow_solve(source, path), repeat)
    reference = median_time(lambda: kkt(solution.lattice, pins), repeat)
    print(
        f"follow path 4x16x4 ({len(pins)} path pins): {ours * 1e3:.1f} ms, KKT of its pins "
        f"alone {reference * 1e3:.1f} ms (ratio {reference / ours:.2f}); largest miss "
        f"{solution.residuals.max():.2e}, folded {solution.folded}; goal under 50 ms"
    )


# -- the walks, in Blender -----------------------------------------------------------------


def _positions(bpy, label, frames):
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture

    return capture(bpy.context, [ControlRef.parse(label)], frames).world_matrices()[:, 0]


def _yaw(matrices: np.ndarray, axis: int) -> np.ndarray:
    """(F,) heading (radians) of one axis of (F, 4, 4) world matrices, about Z."""
    direction = matrices[:, :3, axis]
    return np.arctan2(direction[:, 1], direction[:, 0])


def _distance_to(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(F,) horizontal distance of points (F, 3) from a polyline (N, 3)."""
    a, b = path[:-1, None, :2], path[1:, None, :2]
    p = points[None, :, :2]
    t = np.clip(np.einsum("sfi,sfi->sf", p - a, b - a) / np.einsum("sfi,sfi->sf", b - a, b - a)
                , 0, 1)  # fmt: skip
    return np.linalg.norm(p - (a + t[..., None] * (b - a)), axis=2).min(axis=0)


def walk_run(bpy, controls: str, frames: range, kind: str) -> dict:
    """Follow one path with the scene as it is (the clip loaded), the lattice
    built around ``controls`` (labels by ";", the root first): the goals' figures."""
    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.feet.plants import stored_contacts
    from spacewarp_addon.scene.lattice.paths import follow_path
    from spacewarp_addon.scene.session import LatticeOptions, bake, build_lattice

    context = bpy.context
    refs = [ControlRef.parse(label) for label in controls.split(";")]
    root = refs[0].label
    source = _positions(bpy, root, frames)
    travel = Travel.of(source[:, :3, 3])
    start = source[0, :3, 3] * [1.0, 1.0, 0.0]
    if kind == "quarter turn":
        path = quarter_turn(start, travel.forward, travel.length)
    elif kind == "S-curve":
        path = s_curve(start, travel.forward, travel.length)
    else:
        path = quarter_turn(start, travel.forward, travel.length, 60, angle=np.pi)
    height = max(ob.dimensions.z for ob in {ref.object() for ref in refs})
    if travel.length < 0.5 * height:
        raise ValueError("the root does not travel (an in-place walk): nothing to lay along a path")
    lattice = build_lattice(context, refs, frames[0], frames[-1], LatticeOptions())
    feet = sorted({c.foot for c in stored_contacts(lattice.spacewarp)})
    before = {foot: _positions(bpy, foot, frames)[:, :3, 3] for foot in feet}
    report = follow_path(context, lattice, path)
    bake(context, lattice, BakeSettings("ALL_FRAMES"))
    baked = _positions(bpy, root, frames)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    sway = np.abs(travel.coordinates(source[:, :3, 3])[:, 1])
    off = np.maximum(_distance_to(baked[:, :3, 3], path) - sway, 0.0).mean() / length
    end = np.linalg.norm(baked[-1, :2, 3] - path[-1, :2]) / length
    turned = {
        "quarter turn": 90.0, "S-curve": 0.0, "half turn": 180.0
    }[kind]  # fmt: skip
    axis = int(np.argmax(np.abs(source[0, :3, :3].T @ travel.forward)))  # the root's forward axis
    heading = np.degrees(np.unwrap([_yaw(source, axis)[-1], _yaw(baked, axis)[-1]]))
    heading = (heading[1] - heading[0] + 180.0) % 360.0 - 180.0
    if turned == 180.0 and heading < 0:
        heading += 360.0
    contacts = stored_contacts(lattice.spacewarp)
    # Sliding while planted: the foot's step between consecutive frames both on
    # the ground, against the source's (a hair of the root's step per frame so
    # that a foot still in both counts 1x).
    hair = 1e-3 * travel.length / len(frames)
    slides = []
    for foot in feet:
        mask = np.zeros(len(frames), dtype=bool)
        for c in contacts:
            if c.foot == foot:
                mask[c.start - frames[0] : c.end - frames[0] + 1] = True
        both = mask[1:] & mask[:-1]
        if not both.any():
            continue
        after = _positions(bpy, foot, frames)[:, :3, 3]
        speed = np.linalg.norm(np.diff(after, axis=0), axis=1)[both].mean()
        own = np.linalg.norm(np.diff(before[foot], axis=0), axis=1)[both].mean()
        slides.append((speed + hair) / (own + hair))
    return {
        "off": off, "end": end, "heading": heading, "turned": turned,
        "slide": max(slides, default=float("nan")), "points": lattice.data.points_v,
        "narrowing": report.narrowing, "miss": max(report.residuals) / length,
    }  # fmt: skip


def _clips(bpy):
    """(name, loader, root label, frames) of each walk and the Rigify walk."""
    sys.path.insert(0, str(ROOT / "tests"))
    import tempfile

    out = []
    for name in WALKS:
        path = BVH / f"{name}.bvh"
        if path.exists():
            out.append((name, lambda p=path: _load_bvh(bpy, p), None))
    rigify = str(Path(tempfile.mkdtemp()) / "rigify_walk.blend")
    with _quiet():
        rigify_walk_file(bpy, rigify, 96)

    def rigify_walk():
        with _quiet():
            bpy.ops.wm.open_mainfile(filepath=rigify)

    out.append(
        (
            "rigify walk",
            rigify_walk,
            "rig:torso;rig:foot_ik.L;rig:foot_ik.R;rig:hand_ik.L;rig:hand_ik.R",
        )
    )
    return out


def rigify_walk_file(bpy, path: str, frames: int = 96) -> None:
    """Rigify's basic human walking four steps along -Y over ``frames``, keyed
    every 3 frames (torso, IK feet planted in turn, IK hands), saved to ``path``:
    longer than the tests' ``scenes.make_rigify_walk``."""
    import scenes

    rig = scenes.rigify_basic_human(bpy, frames)
    bones = rig.pose.bones
    step = 0.7  # metres per step
    for f in range(1, frames + 1, 3):
        phase = (f - 1) / frames * 2 * np.pi * 2
        progress = (f - 1) / frames * 4 * step
        bones["torso"].location = (0.02 * np.sin(phase), -progress, 0.02 * np.sin(2 * phase))
        bones["torso"].keyframe_insert("location", frame=f)
        for side, shift in (("L", 0.0), ("R", 0.5)):
            # Each foot stands half its cycle and swings two steps on in the other.
            cycles = (f - 1) / (frames / 4) + shift
            whole, part = np.floor(cycles), cycles % 1.0
            swing = max(part - 0.5, 0.0) * 2.0
            along = (whole + swing) * 2 * step - shift * 2 * step - 0.5 * step
            foot = bones[f"foot_ik.{side}"]
            foot.location = (0.0, -along, 0.12 * np.sin(np.pi * swing))
            foot.keyframe_insert("location", frame=f)
            hand = bones[f"hand_ik.{side}"]
            hand.location = (0.0, -progress + 0.2 * np.cos(phase + 2 * np.pi * shift), 0.0)
            hand.keyframe_insert("location", frame=f)
    bpy.ops.wm.save_as_mainfile(filepath=path)


def _load_bvh(bpy, path):
    from spacewarp_addon.scene.blender.actions import animation_span

    with _quiet():
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.import_anim.bvh(filepath=str(path), update_scene_fps=True)
    rig = bpy.context.active_object
    first, last = animation_span(rig)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = round(first) + 1, round(last)


@contextlib.contextmanager
def _quiet():
    """The importers' and Blender's own output (file descriptor 1) silenced."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def walk_table() -> None:
    import bpy

    import addon_utils

    from spacewarp_addon.scene.blender.controls import default_controls

    addon_utils.enable("spacewarp_addon", default_set=True)
    print("clip                         path          points  root off  end    heading (goal)"
          "   slide  narrowed  largest miss")  # fmt: skip
    for name, load, root in _clips(bpy):
        for kind in ("quarter turn", "S-curve", "half turn"):
            load()
            scene = bpy.context.scene
            label = root or default_controls(scene)[0].label
            first, last = int(scene.frame_start), int(scene.frame_end)
            last = min(last, first + 599)
            if kind != "half turn":
                last = first + (last - first) // 2
            try:
                r = walk_run(bpy, label, range(first, last + 1), kind)
            except ValueError as error:  # a clip that does not travel
                print(f"{name:28s} {kind:12s} {error}")
                continue
            print(
                f"{name:28s} {kind:12s} {r['points']:5d}  {r['off']:7.1%}  {r['end']:5.1%}  "
                f"{r['heading']:6.1f} ({r['turned']:.0f})  {r['slide']:6.2f}  "
                f"{r['narrowing']:7.0%}  {r['miss']:9.1e}"
            )
    print("goals: root off <= 5%, end <= 10%, heading within 20 degrees, slide <= 1.1x")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--walks", action="store_true", help="also the walks, in Blender")
    args = parser.parse_args(argv)
    kernel_table(args.repeat)
    follow_table(args.repeat)
    if args.walks:
        walk_table()


if __name__ == "__main__":
    main()
