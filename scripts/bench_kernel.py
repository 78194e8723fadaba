"""Benchmark the FFD kernel against Blender's own Lattice modifier, side by side.

For each size and interpolation, on a 4 x 4 x 4 lattice with jittered control
points and the same random points (a fifth of them outside the box):

- deform, first evaluation: ``kernel.deform`` on points it has not seen
  (weights included);
- deform, fixed samples: ``FFDWeights.deform`` after the factors were computed
  once (what the live preview does on every lattice edit);
- matrices: ``warp_matrices`` on (N, 4, 4) world matrices (Jacobian and
  polar decomposition included), first evaluation and with ``MatrixWarp``;
- Blender: the same points as a vertex-only mesh under a Lattice modifier,
  re-evaluated through the depsgraph after a lattice edit (Blender has no
  Bernstein mode; its C deform costs the same for every type, so the Bezier
  rows compare against its B-spline).

Ratios are kernel rate / Blender rate, measured in the same run (these 2-core
machines are noisy: compare ratios, not absolute figures). Each figure is the
best of ``--repeat`` runs after a warm-up.

Usage: .venv/bin/python scripts/bench_kernel.py [--sizes 1e4 1e5 1e6] [--repeat 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import bpy

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from spacewarp_addon.kernel import FFDWeights, MatrixWarp, deform, warp_matrices
from spacewarp_addon.scene.lattice.lattice_object import (
    KERNEL_TO_BLENDER,
    kernel_lattice,
    write_points,
)

MODES = ("BEZIER", "LINEAR", "CARDINAL", "CATMULL_ROM", "BSPLINE")


def best_time(run, repeat: int) -> float:
    run()  # warm-up: first touches of big arrays, allocator growth
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return min(times)


def make_scene(points: np.ndarray):
    """A 4x4x4 lattice object and a vertex-only mesh of ``points`` under its modifier."""
    bpy.ops.wm.read_homefile(use_empty=True)
    data = bpy.data.lattices.new("Bench")
    lattice_ob = bpy.data.objects.new("Bench", data)
    bpy.context.scene.collection.objects.link(lattice_ob)
    data.points_u = data.points_v = data.points_w = 4
    lattice_ob.scale = (2.0, 2.0, 2.0)
    mesh = bpy.data.meshes.new("Probe")
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", points.astype(np.float32).ravel())
    mesh_ob = bpy.data.objects.new("Probe", mesh)
    bpy.context.scene.collection.objects.link(mesh_ob)
    mesh_ob.modifiers.new("Lattice", "LATTICE").object = lattice_ob
    bpy.context.view_layer.update()
    return lattice_ob, mesh_ob


def blender_rate(lattice_ob, mesh_ob, repeat):
    """Points per second of the depsgraph re-evaluating the mesh after a lattice edit."""
    n = len(mesh_ob.data.vertices)

    def run():
        lattice_ob.data.update_tag()
        bpy.context.evaluated_depsgraph_get().update()

    seconds = best_time(run, repeat)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    out = np.empty(n * 3, dtype=np.float32)
    mesh_ob.evaluated_get(depsgraph).data.vertices.foreach_get("co", out)
    return n / seconds, out.reshape(-1, 3).astype(float), depsgraph


def run(sizes, repeat):
    rng = np.random.default_rng(0)
    header = (
        f"{'points':>9} {'mode':>8} | {'deform 1st':>11} {'fixed':>9} | {'matrices 1st':>12} "
        f"{'fixed':>9} | {'Blender':>9} | {'1st/Bl':>6} {'fixed/Bl':>8} | {'max err':>8}"
    )
    print("rates in millions per second; err: kernel vs Blender, fraction of the lattice diagonal")
    print(header)
    print("-" * len(header))
    for size in sizes:
        n = int(size)
        points = rng.uniform(-1.2, 1.2, size=(n, 3))  # the box is -1..1: ~42% outside
        lattice_ob, mesh_ob = make_scene(points)
        rest = kernel_lattice(lattice_ob)
        jitter = rng.normal(scale=0.08, size=rest.points.shape)
        write_points(lattice_ob, rest.with_displacements(jitter))
        matrices = np.tile(np.eye(4), (n, 1, 1))
        matrices[:, :3, 3] = points
        for mode in MODES:
            blender_type = KERNEL_TO_BLENDER["BSPLINE" if mode == "BEZIER" else mode]
            for axis in "uvw":
                setattr(lattice_ob.data, f"interpolation_type_{axis}", blender_type)
            blender, blender_points, depsgraph = blender_rate(lattice_ob, mesh_ob, repeat)
            lattice = kernel_lattice(lattice_ob, depsgraph, interpolation=mode)
            first = n / best_time(lambda lat=lattice, p=points: deform(lat, p), repeat)
            weights = FFDWeights(lattice, points)
            fixed = n / best_time(lambda w=weights, lat=lattice: w.deform_soa(lat), repeat)
            matrices_first = n / best_time(
                lambda lat=lattice, m=matrices: warp_matrices(lat, m), repeat
            )
            prepared = MatrixWarp(lattice, matrices)
            matrices_fixed = n / best_time(lambda p=prepared, lat=lattice: p.warp(lat), repeat)
            if mode == "BEZIER":
                error = "   (n/a)"
            else:
                worst = np.abs(deform(lattice, points) - blender_points).max()
                error = f"{worst / lattice.diagonal:8.1e}"
            print(
                f"{n:>9} {mode:>8} | {first / 1e6:11.2f} {fixed / 1e6:9.2f} | "
                f"{matrices_first / 1e6:12.2f} {matrices_fixed / 1e6:9.2f} | "
                f"{blender / 1e6:9.2f} | {first / blender:6.2f} {fixed / blender:8.2f} | {error}"
            )
            del weights, prepared


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", type=float, default=[1e4, 1e5, 1e6])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    run(args.sizes, args.repeat)


if __name__ == "__main__":
    main()
