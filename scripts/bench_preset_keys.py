"""Applying a keyed warp preset: the bulk keying (``keyframe_points.add`` and
``foreach_set``, scene/lattice/presets.py) against inserting the keys one point at a
time as it was done before (``LatticePoint.keyframe_insert``), on the same
lattice, in the same process. Prints keys per second of each and their ratio.

Usage: .venv/bin/python scripts/bench_preset_keys.py [--points 8] [--keys 100]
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
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="spacewarp-bench-"))

import bpy

import addon_utils
import numpy as np

from spacewarp_addon.kernel.preset import Preset


def _lattice(points: int):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 1000
    prop = bpy.data.objects.new("prop", None)
    scene.collection.objects.link(prop)
    for frame, location in ((1, (0, 0, 0)), (1000, (4, 2, 1))):
        prop.location = location
        prop.keyframe_insert("location", frame=frame)
    resolution = (points,) * 3
    assert bpy.ops.spacewarp.build_lattice(controls="prop", resolution=resolution) == {"FINISHED"}
    return next(ob for ob in bpy.data.objects if ob.type == "LATTICE")


def _one_at_a_time(lattice_object, preset) -> None:
    """How a keyed preset was applied before: a key per point, time by time."""
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

    rest = kernel_lattice(lattice_object)
    rest = rest.with_points(rest.rest_points)
    settings = lattice_object.spacewarp
    for t in preset.times:
        write_points(lattice_object, preset.applied(rest, t))
        frame = settings.frame_start + t * (settings.frame_end - settings.frame_start)
        for point in lattice_object.data.points:
            point.keyframe_insert("co_deform", frame=frame)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=8, help="points per axis")
    parser.add_argument("--keys", type=int, default=100, help="preset keys")
    args = parser.parse_args()
    addon_utils.enable("spacewarp_addon", default_set=True)
    from spacewarp_addon.scene.lattice.presets import apply_preset

    resolution = (args.points,) * 3
    rng = np.random.default_rng(0)
    times = np.linspace(0.0, 1.0, args.keys)
    offsets = rng.uniform(-0.03, 0.03, (args.keys, *resolution, 3))
    preset = Preset(resolution, "BEZIER", 0.1, "WORLD", times, offsets)
    keys = args.keys * args.points**3 * 3  # one per point, axis and preset key
    seconds = {}
    for name, apply in (("bulk", apply_preset), ("one at a time", _one_at_a_time)):
        lattice = _lattice(args.points)
        start = time.perf_counter()
        apply(lattice, preset)
        seconds[name] = time.perf_counter() - start
        print(f"{name}: {seconds[name]:.3f} s, {keys / seconds[name]:,.0f} keys/s")
    print(
        f"{args.points}^3 points x {args.keys} keys: bulk is "
        f"{seconds['one at a time'] / seconds['bulk']:.1f}x faster than one at a time"
    )


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)  # Blender 4.5 may deadlock at interpreter exit
