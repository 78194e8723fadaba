"""Stacked layers on every BVH clip: a second lattice's layer baked over a first
at influence 1, the first then at 0, against an Action bake of the second alone
(each layer's change is its own warp's of the source).

Run: .venv/bin/python scripts/check_layer_stack.py [--frames 30]
Prints per clip the largest position difference (a share of the lattice
diagonal) and the largest difference of the world rotation matrices.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import bpy

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the test scenes' helpers

from scenes import bend_lattice

from spacewarp_addon.scene.bake.layer import find_layer
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

CLIPS = Path("/work/shared/data/bvh")


def _world(rig, frames) -> np.ndarray:
    """(F, B, 4, 4) world matrices of every bone as Blender plays them."""
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        out.append([np.array(rig.matrix_world @ pb.matrix) for pb in rig.pose.bones])
    return np.array(out)


def _lattices(rig) -> list:
    """Two lattices, the root and the root with two more bones, bent their own ways."""
    root = next(pb.name for pb in rig.pose.bones if pb.parent is None)
    more = [pb.name for pb in rig.pose.bones if pb.parent is not None][:2]
    made = []
    for seed, bones in enumerate(([root], [root, *more])):
        controls = ";".join(f"{rig.name}:{b}" for b in bones)
        assert bpy.ops.spacewarp.build_lattice(controls=controls) == {"FINISHED"}
        lattice = bpy.context.active_object
        bend_lattice(lattice, np.random.default_rng(seed), 0.3)
        made.append(lattice)
    return made


def check(path: Path, last: int) -> tuple[float, float]:
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(path), update_scene_fps=True)
    rig = bpy.context.active_object
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, last
    first, second = _lattices(rig)
    frames = range(1, last + 1)
    bpy.ops.spacewarp.bake(lattice=second.name)
    alone = _world(rig, frames)
    bpy.ops.spacewarp.revert(lattice=second.name)
    bpy.ops.spacewarp.bake(lattice=first.name, target="LAYER")
    bpy.ops.spacewarp.bake(lattice=second.name, target="LAYER")
    find_layer(rig, first).strips[0].influence = 0.0
    got = _world(rig, frames)
    diagonal = float(kernel_lattice(second).diagonal)
    position = np.linalg.norm(got[..., :3, 3] - alone[..., :3, 3], axis=-1).max() / diagonal
    return position, float(np.abs(got[..., :3, :3] - alone[..., :3, :3]).max())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args(argv)
    import addon_utils

    addon_utils.enable("spacewarp_addon", default_set=True)
    for path in sorted(CLIPS.glob("*.bvh")):
        position, rotation = check(path, args.frames)
        print(f"{path.name:36s} position {position:.2e} of the diagonal, rotation {rotation:.2e}")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else None)
