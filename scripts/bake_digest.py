"""A digest of what a few batch bakes write, to compare two versions bit for bit.

Each case runs ``spacewarp_batch.py`` on a clip of ``tests/data/`` (or the Rigify
walk of ``tests/scenes.py``), opens the .blend it wrote and hashes every
action's F-curves (data path, index, every key's frame, value, handles,
interpolation and handle types, as float64 bytes) and every NLA track and
strip. Run it before and after a change that must not change behaviour: the
lines must be equal.

    .venv/bin/python scripts/bake_digest.py            # a line per case
    .venv/bin/python scripts/bake_digest.py --keep DIR # also keep the outputs
"""

import argparse
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the test scenes double as benchmark scenes

DATA = ROOT / "tests" / "data"
PRESET = ROOT / "demo" / "curve_walk.json"

#: name, input (a clip of tests/data or "rigify"), batch options
CASES = [
    ("walk keep-keys", "cmu_12_03_walk.bvh", ["--frames", "1:120"]),
    ("walk all-frames", "cmu_12_03_walk.bvh", ["--frames", "1:120", "--bake", "all-frames"]),
    ("mh walk layer", "mh_walk1.bvh", ["--target", "layer"]),
    ("boxing all-frames", "boxing_toes_trim.bvh", ["--bake", "all-frames"]),
    ("rokoko plants off", "rokoko_dance_trim.bvh", ["--plants", "off"]),
    ("zombie variations", "fair_zombie_trim.bvh", ["--variations", "2", "--seed", "3"]),
    ("rigify keep-keys", "rigify", []),
    ("rigify layer all-frames", "rigify", ["--target", "layer", "--bake", "all-frames"]),
]


def _hash_fcurves(h, fcurves) -> int:
    keys = 0
    for fc in sorted(fcurves, key=lambda fc: (fc.data_path, fc.array_index)):
        n = len(fc.keyframe_points)
        keys += n
        h.update(f"{fc.data_path}[{fc.array_index}] {n} {fc.extrapolation}".encode())
        for attr in ("co", "handle_left", "handle_right"):
            values = np.zeros(2 * n)
            fc.keyframe_points.foreach_get(attr, values)
            h.update(values.tobytes())
        h.update(
            "".join(
                k.interpolation + k.handle_left_type + k.handle_right_type
                for k in fc.keyframe_points
            ).encode()
        )
        h.update(" ".join(m.type for m in fc.modifiers).encode())
    return keys


def digest(bpy, path: str) -> tuple[int, str]:
    """(key count, hash) of every action and NLA track in the .blend at ``path``."""
    bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    h = hashlib.sha256()
    keys = 0
    for action in sorted(bpy.data.actions, key=lambda a: a.name):
        h.update(action.name.encode())
        for layer in action.layers:
            for strip in layer.strips:
                for bag in strip.channelbags:
                    h.update(bag.slot.identifier.encode())
                    keys += _hash_fcurves(h, bag.fcurves)
    for ob in sorted(bpy.data.objects, key=lambda o: o.name):
        anim = ob.animation_data
        if anim is None:
            continue
        h.update(f"{ob.name} {anim.action.name if anim.action else None}".encode())
        for track in anim.nla_tracks:
            h.update(f"{track.name} {track.mute}".encode())
            for strip in track.strips:
                h.update(
                    f"{strip.name} {strip.action.name} {strip.blend_type} {strip.influence}"
                    f" {strip.frame_start} {strip.frame_end} {strip.extrapolation}".encode()
                )
    return keys, h.hexdigest()[:16]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--keep", help="keep the outputs in this folder")
    args = parser.parse_args(argv)
    import bpy

    from scenes import make_rigify_walk

    work = Path(args.keep or tempfile.mkdtemp(prefix="spacewarp-digest-"))
    work.mkdir(parents=True, exist_ok=True)
    rigify = work / "rigify_walk.blend"
    if not rigify.exists():
        make_rigify_walk(bpy, str(rigify))
    for name, clip, options in CASES:
        source = rigify if clip == "rigify" else DATA / clip
        out = work / (name.replace(" ", "_") + ".blend")
        command = [sys.executable, str(ROOT / "scripts" / "spacewarp_batch.py"), str(source)]
        warp = [] if "--variations" in options else ["--preset", str(PRESET)]
        command += ["-o", str(out), *warp, *options]
        run = subprocess.run(command, capture_output=True, text=True)
        if run.returncode not in (0, 3):
            print(f"{name}: exit {run.returncode}: {run.stderr.strip().splitlines()[-1:]}")
            continue
        keys, value = digest(bpy, str(out))
        print(f"{name:26s} {keys:7d} keys  {value}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
