"""Keys written by the two KEEP_KEYS fallbacks, REFINE and CHANNEL, side by side.

Scene: Rigify's basic human with a hand-keyed walk cycle (a key every 12 frames,
Cycles modifiers), warped by B-spline lattices of several resolutions with a
sharp bump under the feet, so that channels fall back. Printed per lattice: the
controls' F-curve key counts after a REFINE bake and after a CHANNEL bake
(every frame, then simplified), and the channels that fell back.

Then the same walk under three smooth warps an animator makes (a bend of the
path, a local lift, a 1.3x stretch), per bake mode beside ALL_FRAMES+simplify:
keys written, the animator's key frames kept, turning points added (the curve
at a tenth of a frame against the per-frame target, dead band 2% of each
channel's tolerance), handle types changed at the animator's keys, the largest error
of the written curves at every frame and quarter frame (the report's, against
the source evaluated there; every frame only for a plain ALL_FRAMES bake),
and the loop's value and slope jump at the cycle's seam.

Last, three hand-keyed objects under noisy lattices: keys written per mode
against the source's (goal: KEEP_KEYS+REFINE at most twice the source's).

Usage: .venv/bin/python scripts/bench_fallbacks.py
"""

from __future__ import annotations

import itertools
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="spacewarp-bench-"))

import bpy

import addon_utils
import numpy as np
from scenes import RIGIFY_CONTROLS, control_fcurves, make_rigify_cycle

from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

BUMPS = (
    (8, (slice(3, 5), slice(0, 2), slice(0, 2))),
    (10, (slice(4, 6), slice(0, 2), slice(0, 2))),
    (12, (slice(5, 7), slice(0, 3), slice(0, 3))),
    (12, (slice(5, 7), slice(9, 12), slice(0, 3))),
)


def main():
    addon_utils.enable("spacewarp_addon", default_set=True)
    path = str(Path(tempfile.mkdtemp()) / "cycle.blend")
    make_rigify_cycle(bpy, path)
    controls = ";".join(f"rig:{name}" for name in RIGIFY_CONTROLS)
    print(
        f"{'lattice':>8} {'bump (u, v, w points)':>28} | {'REFINE':>6} {'CHANNEL':>7} | fell back"
    )
    for resolution, bump in BUMPS:
        bpy.ops.wm.open_mainfile(filepath=path)
        bpy.ops.spacewarp.build_lattice(
            controls=controls, resolution=(resolution,) * 3, interpolation="BSPLINE"
        )
        lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
        rest = kernel_lattice(lattice)
        offsets = np.zeros(rest.points.shape)
        offsets[bump] = [0.8, -0.8, 0.8] * rest.box_size / (resolution - 1)
        write_points(lattice, rest.with_displacements(offsets))
        rig = bpy.data.objects["rig"]
        counts = []
        for fallback in ("REFINE", "CHANNEL"):
            bpy.ops.spacewarp.bake(lattice=lattice.name, fallback=fallback)
            curves = control_fcurves(rig, RIGIFY_CONTROLS)
            counts.append(sum(len(fc.keyframe_points) for fc in curves.values()))
        fell = lattice.spacewarp.report.count("fell back:")
        where = ",".join(f"{s.start}:{s.stop}" for s in bump)
        print(f"{resolution:>6}^3 {where:>28} | {counts[0]:>6} {counts[1]:>7} | {fell} channels")
    smooth_warps(path)
    three_objects()


def _turning_points(values: np.ndarray, band: float) -> int:
    """Sign changes of the slope of ``values`` (F,), ignoring moves under ``band``."""
    steps = np.diff(values)
    steps = steps[np.abs(steps) > band]
    signs = np.sign(steps)
    return int((signs[1:] != signs[:-1]).sum())


def _channel_tolerance(data_path: str, index: int) -> float:
    """The bake's default tolerance of one F-curve component."""
    from spacewarp_addon.kernel.channels import default_tolerance

    return default_tolerance(data_path.rsplit(".", 1)[-1], index)


def _curve_figures(curves, sources, targets, first, last, band):
    """(keys, key frames kept, turning points added, handle types changed,
    value jump and slope jump (per frame) at the loop's seam)."""
    from spacewarp_addon.scene.blender.actions import evaluate

    keys = kept = turns = handles = 0
    value_jump = slope_jump = 0.0
    fine = np.arange(first, last + 1e-9, 0.1)
    step = 1e-3
    for key, fc in curves.items():
        frames = [k.co[0] for k in fc.keyframe_points]
        keys += len(frames)
        source_frames, source_types = sources.get(key, ([], []))  # new channels: none
        kept += sum(any(abs(f - s) < 1e-3 for f in frames) for s in source_frames)
        types = {round(k.co[0], 3): (k.handle_left_type, k.handle_right_type)
                 for k in fc.keyframe_points}  # fmt: skip
        handles += sum(
            types.get(round(f, 3), t) != t for f, t in zip(source_frames, source_types, strict=True)
        )
        if key in targets:
            played = evaluate(fc, fine)
            # The band is a share of the channel's own tolerance; steps a tenth
            # of a frame long get a tenth of it each.
            share = band * _channel_tolerance(key[0], key[1])
            added = _turning_points(played, share / 10) - _turning_points(targets[key], share)
            turns += max(added, 0)
        if any(m.type == "CYCLES" for m in fc.modifiers):
            # Past the last frame a cycle plays its first again: the seam.
            before, at, after = evaluate(fc, np.array([last - step, last, last + step]))
            value_jump = max(value_jump, abs(after - at) - abs(at - before))
            slope_jump = max(slope_jump, abs((after - at) - (at - before)) / step)
    return keys, kept, turns, handles, max(value_jump, 0.0), slope_jump


def _smooth_warp(lattice, kind: str) -> None:
    rest = kernel_lattice(lattice)
    grid = rest.rest_points
    size = rest.box_size
    centre = grid.reshape(-1, 3).mean(axis=0)
    moved = grid.copy()
    t = (grid[..., 1] - grid[..., 1].min()) / size[1]  # along the walk (Y)
    if kind == "bend":
        moved[..., 0] += 0.3 * size[1] * (2 * t - 1) ** 2
    elif kind == "lift":
        bump = np.exp(-(((t - 0.5) / 0.2) ** 2))
        moved[..., 2] += 0.15 * size[2] * bump
    else:  # stretch
        moved[..., 1] = centre[1] + (grid[..., 1] - centre[1]) * 1.3
    write_points(lattice, rest.with_displacements(moved - grid))


def smooth_warps(path: str) -> None:
    from spacewarp_addon.scene.blender.actions import evaluate

    controls = ";".join(f"rig:{name}" for name in RIGIFY_CONTROLS)
    print()
    print("hand-keyed walk under smooth warps (tolerance 1 mm, 0.1 deg)")
    print(
        f"{'warp':>8} {'bake':>22} | keys | kept | turns+ | handles | curve error "
        "| seam value, slope"
    )
    modes = (("KEEP_KEYS", "REFINE"), ("KEEP_KEYS", "CHANNEL"), ("ALL_FRAMES", None))
    for kind in ("bend", "lift", "stretch"):
        reference = {}
        for mode, fallback in (("ALL_FRAMES", "dense"), *modes):
            bpy.ops.wm.open_mainfile(filepath=path)
            scene = bpy.context.scene
            first, last = scene.frame_start, scene.frame_end
            rig = bpy.data.objects["rig"]
            sources = {
                key: ([k.co[0] for k in fc.keyframe_points],
                      [(k.handle_left_type, k.handle_right_type) for k in fc.keyframe_points])
                for key, fc in control_fcurves(rig, RIGIFY_CONTROLS).items()
            }  # fmt: skip
            bpy.ops.spacewarp.build_lattice(controls=controls)
            lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
            _smooth_warp(lattice, kind)
            options = {"mode": mode}
            if fallback in ("REFINE", "CHANNEL"):
                options["fallback"] = fallback
            if mode == "ALL_FRAMES" and fallback is None:
                options["simplify"] = True
            bpy.ops.spacewarp.bake(lattice=lattice.name, **options)
            curves = control_fcurves(rig, RIGIFY_CONTROLS)
            frames = np.arange(first, last + 1, dtype=float)
            if fallback == "dense":  # the per-frame target of every channel
                reference = {key: evaluate(fc, frames) for key, fc in curves.items()}
                continue
            # The dead band: 2% of each channel's tolerance.
            figures = _curve_figures(curves, sources, reference, first, last, 0.02)
            error = lattice.spacewarp.report.splitlines()[0].split("largest curve error ")[-1]
            error = error.split(" deg")[0] + " deg"
            label = f"{mode}+{fallback or 'simplify'}"
            total = sum(len(s[0]) for s in sources.values())
            print(
                f"{kind:>8} {label:>22} | {figures[0]:4d} | {figures[1]:2d}/{total:<2d}| "
                f"{figures[2]:6d} | {figures[3]:7d} | {error.split(')')[0]:>11} "
                f"| {figures[4]:.2g}, {figures[5]:.2g}"
            )


def three_objects() -> None:
    """Three hand-keyed objects (a key every 12 frames, location and rotation)
    warped by a noisy lattice (every point moved by up to 0.1, 0.2 and 0.3 of
    a cell): keys per bake mode against the source's."""
    from scenes import bend_lattice, keyed_empty

    print()
    print("three keyed objects under a noisy 4x4x4 lattice (tolerance 1 mm, 0.1 deg)")
    modes = (("KEEP_KEYS", "REFINE"), ("KEEP_KEYS", "CHANNEL"), ("ALL_FRAMES", None))
    for amount, (mode, fallback) in itertools.product((0.1, 0.2, 0.3), modes):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        addon_utils.enable("spacewarp_addon", default_set=True)
        scene = bpy.context.scene
        scene.frame_start, scene.frame_end = 1, 61
        rng = np.random.default_rng(5)
        names = []
        for n in range(3):
            keys = [
                (
                    f,
                    rng.normal(scale=1.0, size=3) + [2.0 * n, 0.0, 0.0],
                    rng.normal(scale=0.5, size=3),
                )
                for f in range(1, 62, 12)
            ]
            names.append(keyed_empty(bpy, f"Prop{n}", keys).name)
        source = sum(_object_keys(name) for name in names)
        bpy.ops.spacewarp.build_lattice(controls=";".join(names))
        lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
        bend_lattice(lattice, np.random.default_rng(6), amount=amount)
        options = {"mode": mode}
        if fallback is not None:
            options["fallback"] = fallback
        else:
            options["simplify"] = True
        bpy.ops.spacewarp.bake(lattice=lattice.name, **options)
        keys = sum(_object_keys(name) for name in names)
        error = lattice.spacewarp.report.splitlines()[0].split("largest curve error ")[-1]
        label = mode + "+" + (fallback or "simplify")
        print(
            f"  noise {amount}: {label:>22}: {keys:4d} keys from {source} "
            f"({keys / source:.2f}x), curve error {error.split(' deg')[0]} deg"
        )


def _object_keys(name: str) -> int:
    from spacewarp_addon.scene.blender.actions import channelbag

    bag = channelbag(bpy.data.objects[name], create=False)
    return sum(len(fc.keyframe_points) for fc in bag.fcurves)


if __name__ == "__main__":
    main()
