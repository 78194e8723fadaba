"""Benchmark a whole warp against Blender's own bake, side by side.

Scene: Rigify's basic human rig, generated headless, with a 40,000-vertex body
skinned to it (Armature modifier), as in production; 8 controls (torso, chest,
IK feet and hands, knee targets) animated over ``--frames`` frames.

Spacewarp: the product's own path, as the operators and the batch run it:
``session.build_lattice`` (capture: the controls' F-curves where they decide
their motion, frames stepped for the rest, the body left out of it; contacts)
and ``session.bake`` of a bent lattice keying every frame (``ALL_FRAMES``,
correction passes included), with the capture's share of it (every capture
call) and which controls were captured which way. Blender:
``bpy.ops.nla.bake`` with visual keying of the same bones over the same
frames, which evaluates the whole scene every frame. Then the same lattice
baked as a layer (``target='LAYER'``) against an ACTION bake, in Keep Keys and
All Frames. Ratios are measured in
the same run (these 2-core machines are noisy).

Usage: .venv/bin/python scripts/bench_warp.py [--frames 1000] [--vertices 40000] [--no-layers]
       [--repeats N]
       .venv/bin/python scripts/bench_warp.py --bvh CLIP.bvh [--frames 1000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import bpy

import addon_utils
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the test scenes double as benchmark scenes

from scenes import rigify_basic_human

from spacewarp_addon.scene import session
from spacewarp_addon.scene.bake.curves import BakeSettings
from spacewarp_addon.scene.blender import compat
from spacewarp_addon.scene.blender.controls import ControlRef
from spacewarp_addon.scene.capture import samples as capture_module
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

#: The world-space controls the paper warps: body, IK feet and hands.
WORLD_CONTROLS = ("torso", "chest", "hips", "foot_ik.L", "foot_ik.R", "hand_ik.L", "hand_ik.R")
#: Knee targets follow the spine through a parent-switch (Armature) constraint:
#: modeled from the warped torso, checked on a few evaluated frames.
DEPENDENT_CONTROLS = ("thigh_ik_target.L", "thigh_ik_target.R")
#: Issue 9's set: world-space controls mixed with controls whose parents follow
#: other controls through constraints (the head and the FK arm hang from spine
#: bones that Copy Transforms follow the torso and chest).
MIXED_CONTROLS = (
    "torso",
    "chest",
    "head",
    "foot_ik.L",
    "foot_ik.R",
    "hand_ik.L",
    "hand_ik.R",
    "upper_arm_fk.L",
)
ANIMATED = tuple(dict.fromkeys(WORLD_CONTROLS + DEPENDENT_CONTROLS + MIXED_CONTROLS))


def build_scene(frames: int, vertices: int):
    rig = rigify_basic_human(bpy, frames)

    # The body: a sphere of about ``vertices`` points, each bound to its nearest
    # deforming bone.
    rings = max(8, int(np.sqrt(vertices / 1.6)))
    bpy.ops.mesh.primitive_uv_sphere_add(segments=int(rings * 1.6), ring_count=rings)
    body = bpy.context.active_object
    body.scale = (0.35, 0.25, 0.9)
    body.location = (0, 0, 1.0)
    bpy.ops.object.transform_apply(scale=True, location=True)
    co = np.empty(len(body.data.vertices) * 3, np.float32)
    body.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    deform = [b for b in rig.data.bones if b.use_deform]
    centres = np.array([(np.array(b.head_local) + np.array(b.tail_local)) / 2 for b in deform])
    nearest = np.argmin(((co[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    for i, bone in enumerate(deform):
        members = np.flatnonzero(nearest == i).tolist()
        if members:
            body.vertex_groups.new(name=bone.name).add(members, 1.0, "REPLACE")
    body.modifiers.new("Armature", "ARMATURE").object = rig

    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="POSE")
    rng = np.random.default_rng(0)
    for f in range(1, frames + 1, 12):
        for name in ANIMATED:
            pb = rig.pose.bones[name]
            if pb.bone.use_connect:  # FK bones: rotation only
                pb.rotation_mode = "XYZ"
                pb.rotation_euler = rng.normal(scale=0.2, size=3)
                pb.keyframe_insert("rotation_euler", frame=f)
            else:
                pb.location = rng.normal(scale=0.1, size=3)
                pb.keyframe_insert("location", frame=f)
    bpy.ops.object.mode_set(mode="OBJECT")
    return rig, body


class CaptureTimer:
    """Seconds spent in capture (every call: the lattice's source, the bake's
    checks, quarter frames), by wrapping the one function they all go through."""

    def __init__(self, step_all: bool = False):
        self.seconds = 0.0
        self.step_all = step_all
        self.original = capture_module.capture_with_paths

    def __enter__(self):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            if self.step_all:  # every control by stepping frames, as before F-curves
                kwargs["step_all"] = True
            try:
                return self.original(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        capture_module.capture_with_paths = timed
        session.capture_with_paths = timed
        return self

    def __exit__(self, *exc):
        capture_module.capture_with_paths = self.original
        session.capture_with_paths = self.original


#: The bake mode Spacewarp's path uses (``--mode``).
BAKE_MODE = ["ALL_FRAMES"]


def spacewarp(rig, frames, controls, step_all=False):
    """Stage timings (s) of the product's own path, as the operators and the
    batch run it: ``session.build_lattice`` (capture, contacts) and
    ``session.bake`` of the bent lattice (``ALL_FRAMES``, correction passes
    included), and the capture's share of both; and the bake report.
    ``step_all``: every capture steps frames for every control (as before)."""
    context = bpy.context
    refs = [ControlRef(rig.name, name) for name in controls]
    with CaptureTimer(step_all) as timer:
        t0 = time.perf_counter()
        lattice_ob = session.build_lattice(context, refs, 1, frames)
        t1 = time.perf_counter()
        rest = kernel_lattice(lattice_ob)
        rng = np.random.default_rng(1)
        cell = (rest.box_size / 3).min()
        write_points(
            lattice_ob,
            rest.with_displacements(rng.uniform(-0.25, 0.25, rest.points.shape) * cell),
        )
        t2 = time.perf_counter()
        report = session.bake(context, lattice_ob, BakeSettings(mode=BAKE_MODE[0]))
        t3 = time.perf_counter()
    seconds = {"build": t1 - t0, "bake": t3 - t2, "capture": timer.seconds}
    return {**seconds, "lattice": lattice_ob.name}, report


def fastest_spacewarp(rig, frames, controls, repeats: int):
    """``spacewarp``'s stages and report of the run fastest in total of
    ``repeats``; every lattice but the first reverted and removed, the first
    reverted (kept for the LAYER and ACTION bakes)."""
    best, first = None, None
    for run in range(repeats):
        stages, report = spacewarp(rig, frames, controls)
        lattice_ob = bpy.data.objects[stages["lattice"]]
        session.revert(lattice_ob)
        if run:
            bpy.data.objects.remove(lattice_ob)
        else:
            first = lattice_ob.name
        if best is None or stages["build"] + stages["bake"] < best[0]["build"] + best[0]["bake"]:
            best = stages, report
    return {**best[0], "lattice": first}, best[1]


def controls_alone(rig, frames, controls) -> tuple[float, float]:
    """Seconds of a capture of the controls without the foot-skate bones: as
    the product captures them, and with every control stepping frames."""
    refs = [ControlRef(rig.name, name) for name in controls]
    out = []
    for step_all in (False, True):
        t0 = time.perf_counter()
        capture_module.capture(bpy.context, refs, range(1, frames + 1), step_all=step_all)
        out.append(time.perf_counter() - t0)
    return out[0], out[1]


def layer_against_action(lattice_ob, mode: str, repeats: int = 3) -> tuple[float, float]:
    """Seconds of an ACTION bake and of a LAYER bake (issue 24's goal: at most
    1.2x) of the same lattice in ``mode``, each as the Bake operator runs it
    (``session.bake``: source copies, transaction, the warp between frames),
    each reverted after: the fastest of ``repeats`` runs each, taken in turns."""
    seconds = {"ACTION": [], "LAYER": []}
    for _ in range(repeats):
        for target, times in seconds.items():
            settings = BakeSettings(mode=mode, target=target)
            t0 = time.perf_counter()
            session.bake(bpy.context, lattice_ob, settings)
            times.append(time.perf_counter() - t0)
            session.revert(lattice_ob)
    return min(seconds["ACTION"]), min(seconds["LAYER"])


def blender_bake(rig, frames, controls, repeats: int = 1):
    """Seconds of ``nla.bake`` of the controls, the fastest of ``repeats``
    (each after the first bakes the motion the one before keyed: the same)."""
    context = bpy.context
    context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="POSE")
    for pb in rig.pose.bones:
        compat.set_bone_selected(pb, pb.name in controls)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        bpy.ops.nla.bake(
            frame_start=1,
            frame_end=frames,
            only_selected=True,
            visual_keying=True,
            bake_types={"POSE"},
            use_current_action=True,
        )
        times.append(time.perf_counter() - t0)
    bpy.ops.object.mode_set(mode="OBJECT")
    return min(times)


def bvh_scene(path: str, frames: int):
    """A new empty file with the BVH clip imported; its hips, feet and hands
    (the CMU names) as controls; the frames the clip has, up to ``frames``."""
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=path)
    rig = bpy.context.active_object
    names = ("Hips", "LeftFoot", "RightFoot", "LeftHand", "RightHand")
    controls = tuple(n for n in names if n in rig.pose.bones)
    span = rig.animation_data.action.frame_range
    return rig, controls, min(frames, int(span[1]) - 1)


def compare(label, rig, frames, controls, layers=True, repeats=1):
    """Print one scene's figures: the product's path, the controls' capture
    alone, the same path stepping every control, and ``nla.bake``; with
    ``layers``, the LAYER bake against the ACTION bake too. The product's path
    and ``nla.bake`` each the fastest of ``repeats`` runs."""
    print(
        f"\n{label}: {len(rig.pose.bones)} bones, {len(controls)} controls, {frames} frames, "
        f"Spacewarp bake {BAKE_MODE[0]}"
    )
    stages, report = fastest_spacewarp(rig, frames, controls, repeats)
    total = stages["build"] + stages["bake"]
    print(
        f"  Spacewarp (session.build_lattice + session.bake): build {stages['build']:.3f} s, "
        f"bake {stages['bake']:.3f} s; total {total:.3f} s, capture "
        f"{stages['capture']:.3f} s ({stages['capture'] / total:.0%}); correction passes "
        f"{report.passes - 1}; largest miss "
        f"{max(c.max_position_error for c in report.controls):.1e}; largest curve error "
        f"{report.curve_position_error:.1e}"
    )
    print(f"  {report.capture_summary()}")
    lattice_ob = bpy.data.objects[stages["lattice"]]
    for mode in ("KEEP_KEYS", "ALL_FRAMES") if layers else ():
        action, layer = layer_against_action(lattice_ob, mode)
        print(
            f"  {mode}: ACTION bake {action:.3f} s, LAYER bake {layer:.3f} s; "
            f"ratio (layer / action): {layer / action:.2f}x"
        )
    bpy.data.objects.remove(lattice_ob)
    alone = controls_alone(rig, frames, controls)
    print(
        f"  capture of the controls alone (no foot-skate bones): {alone[0]:.3f} s, "
        f"every control by stepping frames {alone[1]:.3f} s ({alone[1] / alone[0]:.1f}x)"
    )
    stepped, _ = spacewarp(rig, frames, controls, step_all=True)
    stepped_total = stepped["build"] + stepped["bake"]
    # nla.bake of the source motion, no Spacewarp lattice left to react to its frames.
    session.revert(bpy.data.objects[stepped["lattice"]])
    bpy.data.objects.remove(bpy.data.objects[stepped["lattice"]])
    print(
        f"  the same, every control captured by stepping frames (as before): total "
        f"{stepped_total:.3f} s, capture {stepped['capture']:.3f} s "
        f"({stepped['capture'] / stepped_total:.0%})"
    )
    bake = blender_bake(rig, frames, controls, repeats)
    print(f"  Blender nla.bake (visual keying): {bake:.3f} s")
    print(
        f"  ratio (Blender / Spacewarp): {bake / total:.2f}x (stepping every control: "
        f"{bake / stepped_total:.2f}x)"
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--vertices", type=int, default=40000)
    parser.add_argument("--bvh", help="a BVH clip instead of the Rigify scenes (no body)")
    parser.add_argument(
        "--mode",
        default="ALL_FRAMES",
        choices=("ALL_FRAMES", "KEEP_KEYS"),
        help="Spacewarp's bake mode (KEEP_KEYS also warps quarter frames, captured too)",
    )
    parser.add_argument(
        "--no-layers",
        action="store_true",
        help="skip the LAYER against ACTION bakes (most of the run's time)",
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="time Spacewarp's path and nla.bake each this many times, the fastest counts",
    )
    args = parser.parse_args(argv)
    BAKE_MODE[0] = args.mode
    addon_utils.enable("spacewarp_addon", default_set=True)
    if args.bvh:
        rig, controls, frames = bvh_scene(args.bvh, args.frames)
        compare(
            f"BVH clip {Path(args.bvh).name}",
            rig,
            frames,
            controls,
            not args.no_layers,
            args.repeats,
        )
        return
    for label, controls in (
        ("world-space controls", WORLD_CONTROLS),
        ("with dependent knee targets", WORLD_CONTROLS + DEPENDENT_CONTROLS),
        ("mixed set (torso, chest, head, IK feet and hands, FK upper arm)", MIXED_CONTROLS),
    ):
        rig, body = build_scene(args.frames, args.vertices)
        compare(
            f"{label}: Rigify basic human, body {len(body.data.vertices)} vertices",
            rig,
            args.frames,
            controls,
            not args.no_layers,
            args.repeats,
        )


if __name__ == "__main__":
    main()
