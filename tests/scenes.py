"""Test scenes built in real Blender: a Rigify walk, keyed props, simple rigs,
lattice edits, and the contract check of a bake."""

from __future__ import annotations

import numpy as np

from spacewarp_addon.kernel import warp_matrices
from spacewarp_addon.scene.capture.samples import SAMPLES_KEY, SampleSet, capture
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

RIGIFY_CONTROLS = ("torso", "foot_ik.L", "foot_ik.R", "hand_ik.L", "hand_ik.R")
RIGIFY_FK_ARM = ("upper_arm_fk.L", "forearm_fk.L", "hand_fk.L")


def rigify_to_key(bpy, frames: int):
    """``rigify_basic_human`` active and in Pose Mode, for its controls to be
    keyed. Returns the rig."""
    rig = rigify_basic_human(bpy, frames)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="POSE")
    return rig


def rigify_basic_human(bpy, frames: int):
    """A new empty file with Rigify's basic human rig generated headless from its
    metarig (the metarig removed), scene range 1..frames. Returns the rig."""
    import addon_utils

    addon_utils.enable("rigify", default_set=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    bpy.ops.object.armature_basic_human_metarig_add()
    metarig = bpy.context.active_object
    bpy.ops.pose.rigify_generate()
    bpy.data.objects.remove(metarig)
    return bpy.data.objects["rig"]


#: Frames a foot takes from one plant to the next in the hand-keyed Rigify walks:
#: half of it planted, half swinging; the right foot half a stride behind.
STRIDE = 24


def torso_walking(frame: int, step: float) -> tuple:
    """Rigify's torso control's location (its local axes are the world's: X to
    the character's left, -Y forward, Z up) at ``frame`` of a walk of ``step``
    metres a step: travelling with the feet, a little lower than standing (the
    legs reach the feet a half step ahead and behind), highest when one foot
    passes the other, swaying over the standing foot."""
    phase = 2 * np.pi * (frame - 1) / STRIDE
    return (
        0.02 * np.sin(phase),
        -step * (frame - 1) / (STRIDE / 2),
        -0.04 + 0.01 * np.cos(2 * phase),
    )


def foot_walking(frame: int, step: float, side: str) -> tuple:
    """An IK foot control's location at ``frame`` (local axes as the torso's):
    on the ground, still, from half a step ahead of the hips to half a step
    behind them, then swinging two steps on, lifted 0.1 m at mid swing."""
    offset = 0 if side == "L" else STRIDE // 2
    time = frame - 1 - offset
    stride, part = divmod(time, STRIDE)
    planted = -step / 2 - step * offset / (STRIDE / 2) - 2 * step * stride
    if part <= STRIDE // 2:
        return (0.0, planted, 0.0)
    swing = (part - STRIDE // 2) / (STRIDE / 2)
    return (0.0, planted - 2 * step * swing, 0.1 * np.sin(np.pi * swing))


def hand_walking(frame: int, step: float, side: str) -> tuple:
    """An IK hand control's location at ``frame``: travelling with the torso,
    swinging forward as the other side's foot does."""
    phase = 2 * np.pi * (frame - 1) / STRIDE
    sign = 1.0 if side == "L" else -1.0
    along = -step * (frame - 1) / (STRIDE / 2) + sign * 0.2 * np.cos(phase)
    return (0.0, along, 0.03 * np.sin(phase))


def make_rigify_walk(bpy, path: str, frames: int = 49) -> None:
    """Rigify's basic human walking 0.5 m a step along -Y (``torso_walking``,
    ``foot_walking``, ``hand_walking``), its torso, IK feet and hands, hands'
    rotations and the left FK arm keyed every 6 frames (Bezier), from one
    double support (both feet on the ground) to another two strides on; saved
    to ``path``."""
    rig = rigify_to_key(bpy, frames)
    bones = rig.pose.bones
    step = 0.5
    for f in range(1, frames + 1, 6):
        phase = 2 * np.pi * (f - 1) / STRIDE
        bones["torso"].location = torso_walking(f, step)
        bones["torso"].keyframe_insert("location", frame=f)
        for side, sign in (("L", 1.0), ("R", -1.0)):
            foot = bones[f"foot_ik.{side}"]
            foot.location = foot_walking(f, step, side)
            foot.keyframe_insert("location", frame=f)
            hand = bones[f"hand_ik.{side}"]
            hand.location = hand_walking(f, step, side)
            turn = 0.2 * np.sin(phase * sign)
            hand.rotation_quaternion = (np.cos(turn), np.sin(turn), 0, 0)
            hand.keyframe_insert("location", frame=f)
            hand.keyframe_insert("rotation_quaternion", frame=f)
        for i, name in enumerate(RIGIFY_FK_ARM):
            angle = 0.3 * np.sin(phase + i)
            bones[name].rotation_quaternion = (np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0)
            bones[name].keyframe_insert("rotation_quaternion", frame=f)
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.wm.save_as_mainfile(filepath=path)


def keyed_empty(bpy, name: str, keys, rotation_mode="XYZ"):
    """An empty with location and rotation keyed at frames: keys = [(frame, loc, rot)]."""
    ob = bpy.data.objects.new(name, None)
    bpy.context.scene.collection.objects.link(ob)
    ob.rotation_mode = rotation_mode
    for frame, location, rotation in keys:
        ob.location = location
        ob.keyframe_insert("location", frame=frame)
        if rotation is not None:
            if rotation_mode == "QUATERNION":
                ob.rotation_quaternion = rotation
                ob.keyframe_insert("rotation_quaternion", frame=frame)
            else:
                ob.rotation_euler = rotation
                ob.keyframe_insert("rotation_euler", frame=frame)
    return ob


def armature_in_edit_mode(bpy, name: str):
    """A new armature object ``name`` linked to the scene, active, in Edit Mode
    for its bones to be added: (object, armature data)."""
    data = bpy.data.armatures.new(name)
    ob = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    return ob, data


def chain_armature(bpy, name: str, rng, bones=3, rotation_mode="QUATERNION", keys=(1, 20, 40)):
    """An armature with a chain of ``bones`` bones, every bone keyed at ``keys``."""
    ob, data = armature_in_edit_mode(bpy, name)
    parent = None
    for i in range(bones):
        eb = data.edit_bones.new(f"bone{i}")
        eb.head = (i * 0.5, 0.0, 0.3 * i)
        eb.tail = (i * 0.5 + 0.1, 0.4, 0.3 * i + 0.2)
        eb.parent = parent
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    for pb in ob.pose.bones:
        pb.rotation_mode = rotation_mode
    for frame in keys:
        for pb in ob.pose.bones:
            pb.location = rng.normal(scale=0.3, size=3)
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            if rotation_mode == "QUATERNION":
                pb.rotation_quaternion = q
                pb.keyframe_insert("rotation_quaternion", frame=frame)
            elif rotation_mode == "AXIS_ANGLE":
                pb.rotation_axis_angle = (rng.uniform(-2, 2), *rng.normal(size=3))
                pb.keyframe_insert("rotation_axis_angle", frame=frame)
            else:
                pb.rotation_euler = rng.uniform(-1.5, 1.5, size=3)
                pb.keyframe_insert("rotation_euler", frame=frame)
            pb.keyframe_insert("location", frame=frame)
    return ob


def bend_lattice(lattice_ob, rng, amount=0.2):
    """Move every lattice point randomly by up to ``amount`` of a cell: a smooth,
    unfolded warp. Returns the kernel lattice written."""
    rest = kernel_lattice(lattice_ob)
    cell = (rest.box_size / (np.array(rest.resolution) - 1)).min()
    warped = rest.with_displacements(rng.uniform(-amount, amount, rest.points.shape) * cell)
    write_points(lattice_ob, warped)
    return warped


def source_samples(lattice_ob) -> SampleSet:
    return SampleSet.from_idprop(lattice_ob[SAMPLES_KEY])


def bezier_targets(lattice_ob) -> tuple[SampleSet, np.ndarray]:
    """The lattice's captured samples and their warped world matrices (F, C, 4, 4)
    through the lattice as its points are now, Bezier interpolation."""
    samples = source_samples(lattice_ob)
    world = samples.world_matrices()
    warped = kernel_lattice(lattice_ob, interpolation="BEZIER")
    return samples, warp_matrices(warped, world.reshape(-1, 4, 4)).matrices.reshape(world.shape)


def chosen_samples(lattice_ob) -> SampleSet:
    """The captured samples of the controls the lattice was built for (not the
    leg bones captured to keep feet planted)."""
    samples = source_samples(lattice_ob)
    chosen = {item.label for item in lattice_ob.spacewarp.controls}
    samples.controls = [ref for ref in samples.controls if ref.label in chosen]
    return samples


def expected_and_actual(bpy, lattice_ob):
    """The kernel warp of every control's original world matrix with the lattice
    as Blender evaluates it at each frame (a plain frame loop, nothing hidden), and
    the controls' world matrices as Blender evaluates them now. Both (F, C, 4, 4)."""
    settings = lattice_ob.spacewarp
    samples = chosen_samples(lattice_ob)
    source = samples.world_matrices()
    scene = bpy.context.scene
    expected = np.empty_like(source)
    for i, frame in enumerate(samples.frames):
        scene.frame_set(int(frame))
        lattice = kernel_lattice(
            lattice_ob, bpy.context.evaluated_depsgraph_get(), interpolation=settings.interpolation
        )
        expected[i] = warp_matrices(lattice, source[i]).matrices
    actual = capture(bpy.context, samples.controls, samples.frames).world_matrices()
    return expected, actual, source, lattice.diagonal


def location_is_free(ref) -> bool:
    """Whether a control's location channels can all be written."""
    owner = ref.transform_owner()
    if ref.is_bone and owner.bone.use_connect and owner.bone.parent is not None:
        return False
    return not any(owner.lock_location)


def assert_bake_matches_warp(bpy, lattice_ob, position=1e-4, rotation=0.01):
    """The contract: position within ``position`` of the lattice's diagonal where
    the location channels are free, rotation within ``rotation`` degrees, scale
    unchanged, at every frame."""
    expected, actual, source, diagonal = expected_and_actual(bpy, lattice_ob)
    free = np.array([location_is_free(ref) for ref in chosen_samples(lattice_ob).controls])
    position_error = np.linalg.norm(actual[..., :3, 3] - expected[..., :3, 3], axis=-1)
    position_error = position_error[:, free]
    assert position_error.max() <= position * diagonal, position_error.max() / diagonal
    a = actual[..., :3, :3] / np.linalg.norm(actual[..., :3, :3], axis=-2)[..., None, :]
    e = expected[..., :3, :3] / np.linalg.norm(expected[..., :3, :3], axis=-2)[..., None, :]
    cos = (np.trace(np.swapaxes(a, -1, -2) @ e, axis1=-2, axis2=-1) - 1) / 2
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert angle.max() <= rotation, angle.max()
    np.testing.assert_allclose(
        np.linalg.norm(actual[..., :3, :3], axis=-2),
        np.linalg.norm(source[..., :3, :3], axis=-2),
        rtol=1e-4,
    )
    return position_error.max() / diagonal, angle.max()


def fcurve_snapshot(ob) -> dict:
    """{(data_path, index): (K, 2) keys} of every F-curve of ``ob``'s active action."""
    from spacewarp_addon.scene.blender.actions import channelbag, key_values

    bag = channelbag(ob, create=False)
    if bag is None:
        return {}
    return {(fc.data_path, fc.array_index): key_values(fc) for fc in bag.fcurves}


def assert_same_snapshot(after: dict, before: dict) -> None:
    """Two ``fcurve_snapshot``s hold the same curves with the very same keys."""
    assert after.keys() == before.keys()
    for key, keys in before.items():
        np.testing.assert_array_equal(after[key], keys, err_msg=str(key))


def make_rigify_cycle(bpy, path: str, length: int = 48) -> None:
    """Rigify's basic human with an in-place walk cycle keyed by hand: torso, IK
    feet and hands, a key every 12 frames, Bezier, the last key equal to the
    first, and a Cycles modifier on every F-curve. Saved to ``path``."""
    from spacewarp_addon.scene.blender.actions import channelbag

    rig = rigify_to_key(bpy, length + 1)
    bones = rig.pose.bones
    for f in range(1, length + 2, 12):
        phase = (f - 1) / length * 2 * np.pi
        bones["torso"].location = (0.0, 0.03 * np.cos(2 * phase), 0.0)
        bones["torso"].rotation_quaternion = (
            np.cos(0.05 * np.sin(phase)),
            0,
            0,
            np.sin(0.05 * np.sin(phase)),
        )
        bones["torso"].keyframe_insert("location", frame=f)
        bones["torso"].keyframe_insert("rotation_quaternion", frame=f)
        for side, sign in (("L", 1.0), ("R", -1.0)):
            foot = bones[f"foot_ik.{side}"]
            foot.location = (0.0, -sign * 0.3 * np.cos(phase), 0.1 * max(0.0, sign * np.sin(phase)))
            foot.keyframe_insert("location", frame=f)
            hand = bones[f"hand_ik.{side}"]
            hand.location = (0.0, sign * 0.2 * np.cos(phase), 0.0)
            hand.keyframe_insert("location", frame=f)
    bpy.ops.object.mode_set(mode="OBJECT")
    for fcurve in channelbag(rig, create=False).fcurves:
        fcurve.modifiers.new("CYCLES")
    bpy.ops.wm.save_as_mainfile(filepath=path)


def control_fcurves(ob, bone_names) -> dict:
    """{(data_path, index): fcurve} of the named bones' transform channels."""
    from spacewarp_addon.scene.blender.actions import channelbag

    bag = channelbag(ob, create=False)
    return {
        (fc.data_path, fc.array_index): fc
        for fc in bag.fcurves
        if any(f'"{name}"' in fc.data_path for name in bone_names)
    }


def world_errors(bpy, lattice_ob):
    """(F, C) position errors (scene units) and rotation errors (degrees) of the
    controls against the warp of their source, as Blender evaluates them now."""
    expected, actual, _, _ = expected_and_actual(bpy, lattice_ob)
    position = np.linalg.norm(actual[..., :3, 3] - expected[..., :3, 3], axis=-1)
    a = actual[..., :3, :3] / np.linalg.norm(actual[..., :3, :3], axis=-2)[..., None, :]
    e = expected[..., :3, :3] / np.linalg.norm(expected[..., :3, :3], axis=-2)[..., None, :]
    cos = (np.trace(np.swapaxes(a, -1, -2) @ e, axis1=-2, axis2=-1) - 1) / 2
    return position, np.degrees(np.arccos(np.clip(cos, -1, 1)))


def fail_write_at(monkeypatch, addon, call: int) -> list:
    """Make the bake's ``write_solutions`` raise RuntimeError("injected failure")
    at its ``call``-th call (1-based). Returns the list its calls append to."""
    import sys

    bake_module = sys.modules[addon.__name__ + ".scene.bake.curves"]
    original = bake_module.write_solutions
    calls = []

    def failing(solutions, frames, settings, between=None):
        calls.append(1)
        if len(calls) == call:
            raise RuntimeError("injected failure")
        return original(solutions, frames, settings, between)

    monkeypatch.setattr(bake_module, "write_solutions", failing)
    return calls


def build_spacewarp(bpy, bones, armature: str = "rig"):
    """Build a Spacewarp lattice around ``armature``'s ``bones`` with the operator;
    returns the new lattice object."""
    controls = ";".join(f"{armature}:{name}" for name in bones)
    assert bpy.ops.spacewarp.build_lattice(controls=controls) == {"FINISHED"}
    return [ob for ob in bpy.data.objects if ob.type == "LATTICE" and ob.spacewarp.is_warp][-1]


def make_rigify_steps(bpy, path: str, frames: int = 49) -> None:
    """Rigify's basic human walking 0.35 m a step with planted IK feet, keyed by
    hand: the torso and hands keyed every 6 frames (``torso_walking``,
    ``hand_walking``); each foot stands still for half of its 24-frame stride
    (two equal keys) and swings 0.7 m forward, lifted, in the other half (a key
    at mid swing), the right foot half a stride behind. Saved to ``path``."""
    rig = rigify_to_key(bpy, frames)
    bones = rig.pose.bones
    step = 0.35
    for f in range(1, frames + 1, 6):
        bones["torso"].location = torso_walking(f, step)
        bones["torso"].keyframe_insert("location", frame=f)
        for side in "LR":
            bones[f"hand_ik.{side}"].location = hand_walking(f, step, side)
            bones[f"hand_ik.{side}"].keyframe_insert("location", frame=f)
    for side, offset in (("L", 1), ("R", 1 + STRIDE // 2)):
        foot = bones[f"foot_ik.{side}"]
        for plant in range(offset - STRIDE, frames + 1, STRIDE):
            for f in (plant, plant + STRIDE // 2, plant + STRIDE * 3 // 4):
                if 1 <= f <= frames:
                    foot.location = foot_walking(f, step, side)
                    foot.keyframe_insert("location", frame=f)
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.wm.save_as_mainfile(filepath=path)


def scale_lattice(lattice_ob, factors) -> None:
    """Scale a lattice's points about its box centre by ``factors`` (3,)."""
    rest = kernel_lattice(lattice_ob)
    grid = rest.rest_points
    centre = grid.reshape(-1, 3).mean(axis=0)
    moved = centre + (grid - centre) * np.asarray(factors, dtype=float)
    write_points(lattice_ob, rest.with_displacements(moved - grid))


def same_document(a, b) -> bool:
    """Equal report documents, but for the last bits of floats: another process
    (Blender's own Python, a farm task in the session's environment) may have
    BLAS pick another kernel. Errors near zero compare to 1e-12 scene units."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_document(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same_document(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= max(1e-9 * max(abs(a), abs(b)), 1e-12)
    return a == b


def comparable_report(report: dict) -> dict:
    """A batch report without what differs between two runs of the same job
    (its timings, output and input paths; each must be there)."""
    report = dict(report)
    for key in ("timings", "output", "input"):
        report.pop(key)
    return report


def world_now(bpy, refs) -> np.ndarray:
    """(C, 4, 4) world matrices of the controls ``refs`` as Blender shows them now."""
    bpy.context.view_layer.update()
    out = []
    for ref in refs:
        ob = ref.object()
        if ref.is_bone:
            out.append(np.array(ob.matrix_world) @ np.array(ob.pose.bones[ref.bone_name].matrix))
        else:
            out.append(np.array(ob.matrix_world))
    return np.array(out)


def played_matrices(bpy, ob, frames) -> np.ndarray:
    """(F, 4, 4) world matrices of the object ``ob`` as Blender plays them at ``frames``."""
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        out.append(np.array(ob.matrix_world))
    return np.array(out)


def played_heads(bpy, rig, frames, names) -> np.ndarray:
    """(F, B, 3) world positions of the heads of ``rig``'s bones ``names`` as
    Blender plays them at ``frames``."""
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        out.append([np.array(rig.matrix_world @ rig.pose.bones[n].head) for n in names])
    return np.array(out)


def world_at(bpy, frame, refs) -> np.ndarray:
    """(C, 4, 4) world matrices of the controls ``refs`` at ``frame``."""
    bpy.context.scene.frame_set(frame)
    return world_now(bpy, refs)


def travel_cycle(rig, distance=1.4) -> None:
    """The torso and feet of a Rigify cycle travel ``distance`` per cycle along
    their local Y: their last key that much past the first, Cycles repeating
    with offset."""
    for key, fcurve in control_fcurves(rig, ("torso", "foot_ik.L", "foot_ik.R")).items():
        if not key[0].endswith("location") or key[1] != 1:
            continue
        first, last = fcurve.keyframe_points[0].co.x, fcurve.keyframe_points[-1].co.x
        for point in fcurve.keyframe_points:
            shift = distance * (point.co.x - first) / (last - first)
            point.co.y += shift
            point.handle_left.y += shift
            point.handle_right.y += shift
        fcurve.update()
        cycles = fcurve.modifiers[0]
        cycles.mode_before = cycles.mode_after = "REPEAT_OFFSET"


#: BVH clips of tests/data: (file, the up axis that stands it, its left leg's
#: (thigh, shin, foot) bones; the right one's is mirrored by name).
BVH_CLIPS = [
    ("cmu_12_03_walk.bvh", "Y", ("LeftUpLeg", "LeftLeg", "LeftFoot")),
    ("cmu_10_01_soccer_kick.bvh", "Y", ("LeftHip", "LeftKnee", "LeftAnkle")),
    ("mh_walk1.bvh", "Z", ("UpLeg_L", "LoLeg_L", "Foot_L")),
    ("mh_zombieWalk1.bvh", "Z", ("UpLeg_L", "LoLeg_L", "Foot_L")),
    ("fair_zombie_trim.bvh", "Z", ("LeftUpLeg", "LeftLeg", "LeftFoot")),
    ("rokoko_dance_trim.bvh", "Y", ("LeftUpLeg", "LeftLeg", "LeftFoot")),
    ("boxing_toes_trim.bvh", "Y", ("LeftHip", "LeftKnee", "LeftAnkle")),
    ("boxing_toes_1_600.bvh", "Y", ("LeftHip", "LeftKnee", "LeftAnkle")),
]
#: Rigify's basic human: its legs' (thigh, shin, foot) bones, left then right.
RIGIFY_LEGS = [(f"ORG-thigh.{s}", f"ORG-shin.{s}", f"ORG-foot.{s}") for s in ("L", "R")]


def mirrored(leg) -> tuple:
    """The right side's names of a left leg's bones."""
    return tuple(
        n.replace("Left", "Right").replace("_L", "_R").replace("left", "right") for n in leg
    )


def hips_and_feet(bpy, rig, legs, frames) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """World positions read after frame_set at each of ``frames``: the hips
    (F, 3) (the middle of the thigh heads) and the foot bones' heads (F, L, 3),
    each leg's lowest foot point's height (F, L) (world Z, of the heads and tails
    of the foot and the bones below it), scene units; and the legs' mean length
    at rest (thigh plus shin)."""
    bones = rig.pose.bones
    below = [[b.name for b in [bones[foot], *bones[foot].children_recursive]] for *_, foot in legs]
    world = np.array(rig.matrix_world)

    def points(names, ends=("head",)):
        local = [(*getattr(bones[n], end), 1.0) for n in names for end in ends]
        return (np.array(local) @ world.T)[:, :3]

    hips, heads, lowest = [], [], []
    for frame in frames:
        bpy.context.scene.frame_set(int(frame))
        hips.append(points([thigh for thigh, *_ in legs]).mean(axis=0))
        heads.append(points([foot for *_, foot in legs]))
        lowest.append([points(names, ("head", "tail"))[:, 2].min() for names in below])
    scale = np.linalg.norm(world[:3, :3], axis=0).mean()
    length = np.mean([rig.data.bones[t].length + rig.data.bones[s].length for t, s, _ in legs])
    return np.array(hips), np.array(heads), np.array(lowest), float(length * scale)
