"""Keys written by the two KEEP_KEYS fallbacks, REFINE and CHANNEL, side by side.

Scene: Rigify's basic human with a hand-keyed walk cycle (a key every 12 frames,
Cycles modifiers), warped by B-spline lattices of several resolutions with a
sharp bump under the feet, so that channels fall back. Printed per lattice: the
controls' F-curve key counts after a REFINE bake and after a CHANNEL bake
(every frame, then simplified), and the channels that fell back.

Usage: .venv/bin/python scripts/bench_fallbacks.py
"""

from __future__ import annotations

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

from spacewarp_addon.scene.lattice_object import kernel_lattice, write_points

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


if __name__ == "__main__":
    main()
