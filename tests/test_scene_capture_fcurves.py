"""Capture without stepping frames: the bulk F-curve evaluator against
Blender's own ``FCurve.evaluate``, F-curve capture against ``frame_set``
capture (every rotation mode, inherit setting, quarter frames), the choice of
frame stepping where a constraint, driver or NLA strip is in a chain, and whole
bakes through either path.

Blender holds channels and matrices in float32: "equal" below is to the
float32 rounding of the values compared (the evaluator matches Blender's
float32 arithmetic operation for operation; the matrices are composed in
float64 and rounded once)."""

import json

import numpy as np
import pytest
from conftest import ROOT
from scenes import RIGIFY_CONTROLS, RIGIFY_FK_ARM, bend_lattice, fcurve_snapshot

pytestmark = pytest.mark.blender

QUARTERS = np.arange(-6.0, 36.0, 0.25)


def _ulps(a, b) -> float:
    """The largest difference of a and b in float32 ulps of their magnitude
    (the largest magnitude in each array's last two axes, for matrices)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.maximum(np.abs(a), np.abs(b))
    if a.ndim >= 2:
        scale = np.broadcast_to(scale.max(axis=(-2, -1), keepdims=True), scale.shape)
    spacing = np.spacing(np.maximum(scale, 1e-30).astype(np.float32)).astype(float)
    return float((np.abs(a - b) / spacing).max())


def _keyed_curve(ob, prop, frames, values, rng, **settings):
    """A custom property of ``ob`` keyed at frames; ``settings`` applied to every key."""
    from spacewarp_addon.scene.blender.actions import channelbag

    ob[prop] = 0.0
    for frame, value in zip(frames, values, strict=True):
        ob[prop] = float(value)
        ob.keyframe_insert(f'["{prop}"]', frame=frame)
    fcurve = channelbag(ob, create=False).fcurves.find(f'["{prop}"]')
    handles = settings.pop("handles", None)
    for key in fcurve.keyframe_points:
        for name, value in settings.items():
            setattr(key, name, value)
        if handles:
            key.handle_left_type = key.handle_right_type = handles
            if handles in ("ALIGNED", "FREE"):
                # Long handles: the segment's handles cross (the correction's case).
                key.handle_left = (key.co[0] - rng.uniform(0.5, 9.0), key.co[1] + rng.normal())
                key.handle_right = (key.co[0] + rng.uniform(0.5, 9.0), key.co[1] + rng.normal())
    fcurve.update()
    return fcurve


def test_bulk_evaluation_equals_blender_fcurve_evaluate(empty_scene):
    import bpy

    from spacewarp_addon.kernel.fcurve_eval import EASINGS, INTERPOLATIONS, evaluate
    from spacewarp_addon.scene.capture.fcurves import read_curves, unmodeled

    ob = bpy.data.objects.new("Curves", None)
    empty_scene.collection.objects.link(ob)
    rng = np.random.default_rng(5)
    frames = (1, 5, 9.5, 14, 20)
    curves = []
    for extrapolation in ("CONSTANT", "LINEAR"):
        for ipo in INTERPOLATIONS:
            kinds = (
                [{"handles": h} for h in ("AUTO", "AUTO_CLAMPED", "VECTOR", "ALIGNED", "FREE")]
                if ipo == "BEZIER"
                else [{"easing": e} for e in EASINGS]
            )
            for kind in kinds:
                settings = dict(
                    interpolation=ipo,
                    back=rng.uniform(0.5, 3.0),
                    amplitude=float(rng.choice([0.0, 0.3, 3.0])),
                    period=float(rng.choice([0.0, 2.0])),
                    **kind,
                )
                values = rng.normal(size=len(frames))
                fcurve = _keyed_curve(ob, f"p{len(curves)}", frames, values, rng, **settings)
                fcurve.extrapolation = extrapolation
                curves.append(fcurve)
    for mode in ("REPEAT", "REPEAT_OFFSET", "MIRROR"):
        for count in (0, 1, 2):
            fcurve = _keyed_curve(ob, f"c{len(curves)}", (3, 7, 12), rng.normal(size=3), rng)
            cycles = fcurve.modifiers.new("CYCLES")
            cycles.mode_before = cycles.mode_after = mode
            cycles.cycles_before, cycles.cycles_after = count, count + 1
            curves.append(fcurve)
    assert all(unmodeled(f) is None for f in curves)
    # Quarter frames far outside the keys, and times a hair off a key.
    times = np.concatenate([QUARTERS, [5.00005, 9.49995, 1.00001, 19.9999]])
    ours = evaluate(read_curves(curves), times)
    blender = np.array([[f.evaluate(t) for t in times] for f in curves], dtype=np.float32)
    assert _ulps(ours, blender) <= 1.0
    # The few that differ differ in a sine's last bit (libm against NumPy).
    assert (ours == blender).mean() > 0.999


def _edit_bone(armature, name, head, tail, parent=None, roll=0.0, connect=False):
    bone = armature.edit_bones.new(name)
    bone.head, bone.tail, bone.roll = head, tail, roll
    bone.parent = armature.edit_bones[parent] if parent else None
    bone.use_connect = connect
    return bone


def _key_channels(pb, rng, frames, interpolations, cycles=False, uniform=False):
    """Location, rotation (in the bone's mode) and scale keyed at ``frames``
    (``uniform``: scale the same on every axis, not keyed)."""
    from spacewarp_addon.scene.blender.actions import channelbag

    rotation = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}
    path = rotation.get(pb.rotation_mode, "rotation_euler")
    for frame in frames:
        pb.location = rng.normal(scale=0.3, size=3)
        width = 4 if path != "rotation_euler" else 3
        pb.rotation_quaternion = pb.rotation_axis_angle = rng.normal(size=4)
        pb.rotation_euler = rng.normal(size=3)
        pb.scale = (1.3, 1.3, 1.3) if uniform else rng.uniform(0.6, 1.5, size=3)
        for channel in ("location", path) if uniform else ("location", path, "scale"):
            pb.keyframe_insert(channel, frame=frame)
        assert width
    bag = channelbag(pb.id_data, create=False)
    for fcurve in bag.fcurves:
        if f'"{pb.name}"' not in fcurve.data_path:
            continue
        for i, key in enumerate(fcurve.keyframe_points):
            key.interpolation = interpolations[(i + fcurve.array_index) % len(interpolations)]
            key.easing = ("AUTO", "EASE_IN", "EASE_OUT", "EASE_IN_OUT")[i % 4]
        # Scale held beyond the keys: never through zero (where shear is undefined).
        linear = fcurve.array_index % 2 and not fcurve.data_path.endswith("scale")
        fcurve.extrapolation = "LINEAR" if linear else "CONSTANT"
        if cycles:
            fcurve.modifiers.new("CYCLES").mode_after = "REPEAT_OFFSET"
        fcurve.update()


def _inherit_rig(bpy, scene):
    """An armature object (moved, turned, scaled) whose bones try every rotation
    mode and inherit setting below animated, non-uniformly scaled parents."""
    from spacewarp_addon.kernel.channels import INHERIT_SCALE_MODES, ROTATION_MODES

    data = bpy.data.armatures.new("Inherit")
    ob = bpy.data.objects.new("Inherit", data)
    scene.collection.objects.link(ob)
    ob.location, ob.rotation_euler, ob.scale = (1.0, -2.0, 0.5), (0.3, -0.2, 1.1), (1.2, 1.2, 1.2)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    _edit_bone(data, "base", (0, 0, 0), (0, 0.2, 1.0), roll=0.4)
    _edit_bone(data, "scaler", (0, 0.2, 1.0), (0.3, 0.1, 1.6), "base", roll=-0.7, connect=True)
    for i, mode in enumerate(ROTATION_MODES):
        _edit_bone(data, f"rot_{mode}", (0.1 * i, 0, 1), (0.1 * i + 0.2, 0.5, 1.3), "base", 0.2 * i)
    for i, mode in enumerate(INHERIT_SCALE_MODES):
        head = (0.4, 0.1 * i, 1.7)
        _edit_bone(data, f"scale_{mode}", head, (0.5, 0.1 * i + 0.3, 2.0), "scaler", 0.3 * i)
    # Along the scaler, as it rests: no shear from its non-uniform scale.
    _edit_bone(data, "along", (0.3, 0.1, 1.6), (0.6, 0.0, 2.2), "scaler", roll=-0.7, connect=True)
    _edit_bone(data, "no_rotation", (0.3, 0.2, 1.6), (0.6, 0.2, 1.9), "scaler")
    _edit_bone(data, "no_local", (0.3, 0.2, 1.6), (0.3, 0.6, 1.9), "scaler", roll=1.0)
    _edit_bone(data, "tip", (0.3, 0.6, 1.9), (0.4, 0.9, 2.1), "no_local", connect=True)
    bpy.ops.object.mode_set(mode="OBJECT")
    for mode in INHERIT_SCALE_MODES:
        data.bones[f"scale_{mode}"].inherit_scale = mode
    data.bones["along"].inherit_scale = "FIX_SHEAR"
    data.bones["no_rotation"].use_inherit_rotation = False
    data.bones["no_local"].use_local_location = False
    rng = np.random.default_rng(11)
    bezier_and_easings = ("BEZIER", "LINEAR", "SINE", "BACK", "ELASTIC", "CONSTANT", "BOUNCE")
    for i, pb in enumerate(ob.pose.bones):
        pb.rotation_mode = pb.name[4:] if pb.name.startswith("rot_") else ROTATION_MODES[i % 8]
        keys = (1, 7, 13.5, 20)
        # A uniformly scaled base: the scaler below it turns without shear.
        _key_channels(pb, rng, keys, bezier_and_easings, i % 3 == 0, pb.name == "base")
    return ob


def _both_ways(bpy, refs, frames, extra_bones=None):
    from spacewarp_addon.scene.capture.samples import capture, capture_with_paths

    fast, paths = capture_with_paths(bpy.context, refs, frames, extra_bones=extra_bones)
    stepped = capture(bpy.context, refs, frames, extra_bones=extra_bones, step_all=True)
    return fast, stepped, paths


def _assert_same_samples(fast, stepped, matrix_ulps=16.0):
    """Same fields and bones; channels to the float32 ulp, matrices to what
    Blender's own float32 products through a chain round off (a few ulps of
    their largest entry)."""
    assert fast.controls == stepped.controls
    np.testing.assert_array_equal(fast.frames, stepped.frames)
    assert fast.armatures.keys() == stepped.armatures.keys()
    assert fast.objects.keys() == stepped.objects.keys()
    for name, a in fast.armatures.items():
        b = stepped.armatures[name]
        assert a.bones == b.bones and a.extra.keys() == b.extra.keys()
        assert a.pose.shape == b.pose.shape and a.world.shape == b.world.shape
        np.testing.assert_array_equal(a.world, b.world)
        assert _ulps(a.pose, b.pose) <= matrix_ulps
        for k in a.channels:
            assert _ulps(a.channels[k], b.channels[k]) <= 1.0, k
        for bone in a.extra:
            assert _ulps(a.extra[bone], b.extra[bone]) <= matrix_ulps
    for name, a in fast.objects.items():
        b = stepped.objects[name]
        assert _ulps(a.world, b.world) <= matrix_ulps and _ulps(a.basis, b.basis) <= matrix_ulps
        for k in a.channels:
            assert _ulps(a.channels[k], b.channels[k]) <= 1.0, k
    assert _ulps(fast.world_matrices(), stepped.world_matrices()) <= matrix_ulps * 2


def test_bone_chains_from_fcurves_equal_frame_stepping(empty_scene):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef, ordered

    ob = _inherit_rig(bpy, empty_scene)
    refs = ordered([ControlRef(ob.name, pb.name) for pb in ob.pose.bones])
    fast, stepped, paths = _both_ways(bpy, refs, QUARTERS)
    # Below the non-uniformly scaled scaler, Fix Shear's product is sheared
    # (Blender orthogonalizes it): frames are stepped for that one bone.
    sheared = "frames (scale_FIX_SHEAR inherits scale FIX_SHEAR from a sheared parent)"
    assert paths.pop(f"{ob.name}:scale_FIX_SHEAR") == sheared
    assert set(paths.values()) == {"F-curves"}
    _assert_same_samples(fast, stepped)
    # The motion is real: every bone moves, and the connected tip ignores its location.
    pose = fast.armatures[ob.name].pose
    assert (np.ptp(pose[..., :3, 3], axis=0).max(axis=-1) > 1e-3).all()


def test_object_controls_from_fcurves_equal_frame_stepping(empty_scene):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef

    rng = np.random.default_rng(4)
    holder = bpy.data.objects.new("Holder", None)
    empty_scene.collection.objects.link(holder)
    holder.location, holder.rotation_euler, holder.scale = (1, 2, 0), (0.2, 0.5, -1), (2, 1, 0.5)
    refs = []
    for mode in ("XYZ", "ZXY", "QUATERNION", "AXIS_ANGLE"):
        ob = bpy.data.objects.new(f"Prop_{mode}", None)
        empty_scene.collection.objects.link(ob)
        ob.rotation_mode = mode
        ob.delta_location, ob.delta_scale = (0.1, -0.3, 0.2), (1.1, 0.9, 1.3)
        ob.delta_rotation_euler = (0.3, 0.1, -0.4)
        ob.delta_rotation_quaternion = (0.9, 0.1, 0.3, -0.2)
        if mode == "ZXY":
            ob.parent = holder
            ob.matrix_parent_inverse = np.linalg.inv(np.array(holder.matrix_world)).T.tolist()
        path = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}
        for frame in (1, 9, 17.25):
            ob.location, ob.scale = rng.normal(size=3), rng.uniform(0.5, 2, size=3)
            ob.rotation_quaternion = ob.rotation_axis_angle = rng.normal(size=4)
            ob.rotation_euler = rng.normal(size=3)
            for channel in ("location", path.get(mode, "rotation_euler"), "scale"):
                ob.keyframe_insert(channel, frame=frame)
        refs.append(ControlRef(ob.name))
    fast, stepped, paths = _both_ways(bpy, refs, QUARTERS)
    assert set(paths.values()) == {"F-curves"}
    _assert_same_samples(fast, stepped)


def _chain_rig(bpy, scene):
    """Bones a (keyed), b below a with a Copy Rotation from a, c below b (keyed),
    d keyed and driven, e below a parent switch held by a static root."""
    data = bpy.data.armatures.new("Chains")
    ob = bpy.data.objects.new("Chains", data)
    scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    _edit_bone(data, "root", (0, 0, 0), (0, 0.5, 0))
    _edit_bone(data, "a", (0, 0, 0), (0, 0, 1))
    _edit_bone(data, "b", (0, 0, 1), (0, 0.2, 1.5), "a")
    _edit_bone(data, "c", (0, 0.2, 1.5), (0, 0.4, 2), "b")
    _edit_bone(data, "d", (1, 0, 0), (1, 0, 1))
    _edit_bone(data, "switch", (2, 0, 0), (2, 0, 0.5))
    _edit_bone(data, "e", (2, 0, 0.5), (2, 0.3, 1), "switch")
    bpy.ops.object.mode_set(mode="OBJECT")
    pose = ob.pose.bones
    copy = pose["b"].constraints.new("COPY_ROTATION")
    copy.target, copy.subtarget = ob, "a"
    switch = pose["switch"].constraints.new("ARMATURE")
    for target_bone, weight in (("root", 1.0), ("a", 0.0)):
        target = switch.targets.new()
        target.target, target.subtarget, target.weight = ob, target_bone, weight
    pose["e"]["parent"] = 1.0  # drives the switch's weights, keyed by nobody
    for index in range(2):
        driver = switch.targets[index].driver_add("weight").driver
        driver.type = "SCRIPTED"
        variable = driver.variables.new()
        variable.targets[0].id = ob
        variable.targets[0].data_path = 'pose.bones["e"]["parent"]'
        driver.expression = f"var == {1 - index}"
    rng = np.random.default_rng(8)
    for name in ("a", "c", "d", "e"):
        pose[name].rotation_mode = "XYZ"
        _key_channels(pose[name], rng, (1, 10, 20), ("BEZIER",))
    driver = pose["d"].driver_add("location", 2).driver
    driver.type, driver.expression = "SCRIPTED", "frame * 0.01"
    return ob


def test_constraints_and_drivers_in_the_chain_step_frames(empty_scene):
    import bpy

    from spacewarp_addon.scene.blender.controls import ControlRef, ordered

    ob = _chain_rig(bpy, empty_scene)
    refs = ordered([ControlRef(ob.name, n) for n in ("a", "c", "d", "e")])
    fast, stepped, paths = _both_ways(bpy, refs, np.arange(1.0, 25.0, 0.25))
    assert paths == {
        "Chains:a": "F-curves",
        "Chains:c": "frames (constraint on b)",
        "Chains:d": "frames (driver on d)",
        "Chains:e": "F-curves",  # below a parent switch that nothing animated moves
    }
    _assert_same_samples(fast, stepped)
    # The driver moves d: from its F-curves alone it would not.
    z = fast.world_matrices()[:, [r.label for r in refs].index("Chains:d"), 2, 3]
    assert np.ptp(np.diff(z)) > 0
    # The switch follows an animated bone once its weight is keyed: e steps frames.
    ob.pose.bones["e"]["parent"] = 0.0
    ob.pose.bones["e"].keyframe_insert('["parent"]', frame=1)
    _, _, paths = _both_ways(bpy, refs, np.arange(1.0, 5.0))
    assert paths["Chains:e"] == "frames (constraint on switch)"
    # Drivers on the armature data: a bone's visibility changes no pose, an
    # inherit setting does (every bone then steps frames).
    ob.data.bones["a"].driver_add("hide").driver.expression = "0"
    _, _, paths = _both_ways(bpy, refs, np.arange(1.0, 5.0))
    assert paths["Chains:a"] == "F-curves"
    ob.data.bones["c"].driver_add("use_inherit_rotation").driver.expression = "1"
    _, _, paths = _both_ways(bpy, refs, np.arange(1.0, 5.0))
    why = 'frames (armature data bones["c"].use_inherit_rotation animated)'
    assert set(paths.values()) == {why}
    ob.data.animation_data_clear()
    # An NLA strip blends the action: every bone steps frames.
    track = ob.animation_data.nla_tracks.new()
    track.strips.new("strip", 1, ob.animation_data.action)
    fast, stepped, paths = _both_ways(bpy, refs, np.arange(1.0, 5.0))
    assert set(paths.values()) == {"frames (NLA strips)"}


def _bake_both_ways(bpy, make_lattice, settings):
    """Bake the lattice ``make_lattice()`` builds (in a scene of its own) with
    its source captured from F-curves, then again in a new copy of the scene
    with its source captured by stepping frames: the two key snapshots and
    the first report. (A new scene, not a revert: a revert leaves a baked
    value in channels the bake gave new F-curves, see the report.)"""
    from spacewarp_addon.scene import session
    from spacewarp_addon.scene.capture.samples import SAMPLES_KEY, SampleSet, capture
    from spacewarp_addon.scene.feet.skate_bones import RISKS_KEY, extra_bones

    snapshots, reports = [], []
    for step_all in (False, True):
        lattice = make_lattice()
        samples = SampleSet.from_idprop(lattice[SAMPLES_KEY])
        if step_all:
            extras = extra_bones(json.loads(lattice[RISKS_KEY]))
            lattice[SAMPLES_KEY] = capture(
                bpy.context, samples.controls, samples.frames, extra_bones=extras, step_all=True
            ).to_idprop()
        reports.append(session.bake(bpy.context, lattice, settings))
        owners = {ref.object() for ref in samples.controls}
        snapshots.append({ob.name: fcurve_snapshot(ob) for ob in owners})
    return *snapshots, reports[0]


def _assert_same_bakes(fast, stepped, size: float) -> None:
    """The same curves with keys on the same frames, values within float32
    round-off: locations to 1e-7 of the motion's ``size`` (scene units),
    rotations and scales to 1e-6. (Where a bake re-fits followers from
    evaluated frames, Blender's float32 evaluation shows there too.)"""
    assert fast.keys() == stepped.keys()
    for name, curves in fast.items():
        assert curves.keys() == stepped[name].keys()
        for key, keys in curves.items():
            other = stepped[name][key]
            assert keys.shape == other.shape, key
            np.testing.assert_array_equal(keys[:, 0], other[:, 0])
            limit = 1e-7 * size if key[0].endswith("location") else 1e-6
            assert np.abs(keys[:, 1] - other[:, 1]).max() <= limit, key


def _latest_lattice(bpy):
    return [ob for ob in bpy.data.objects if ob.type == "LATTICE"][-1]


def _size(bpy) -> float:
    """The diagonal of the latest lattice's box (scene units)."""
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

    return float(kernel_lattice(_latest_lattice(bpy)).diagonal)


def test_rigify_walk_bakes_the_same_through_either_capture(rigify_walk_file):
    import bpy

    from spacewarp_addon.scene.bake.curves import BakeSettings

    controls = [f"rig:{n}" for n in (*RIGIFY_CONTROLS, RIGIFY_FK_ARM[0])]

    def make_lattice():
        bpy.ops.wm.open_mainfile(filepath=rigify_walk_file)
        assert bpy.ops.spacewarp.build_lattice(controls=";".join(controls)) == {"FINISHED"}
        bend_lattice(_latest_lattice(bpy), np.random.default_rng(6), amount=0.3)
        return _latest_lattice(bpy)

    fast, stepped, report = _bake_both_ways(bpy, make_lattice, BakeSettings(mode="ALL_FRAMES"))
    _assert_same_bakes(fast, stepped, _size(bpy))
    assert report.captured["rig:torso"] == "F-curves"
    assert report.captured["rig:foot_ik.L"] == "F-curves"
    assert report.captured["rig:upper_arm_fk.L"].startswith("frames (constraint on")
    assert "Captured from F-curves: " in report.as_text()


def test_bvh_clip_bakes_the_same_through_either_capture(empty_scene):
    import bpy

    from spacewarp_addon.scene.bake.curves import BakeSettings

    def make_lattice():
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.import_anim.bvh(filepath=str(ROOT / "tests" / "data" / "cmu_12_03_walk.bvh"))
        rig = bpy.context.active_object
        controls = [f"{rig.name}:{b}" for b in ("Hips", "LeftFoot", "RightUpLeg")]
        result = bpy.ops.spacewarp.build_lattice(
            controls=";".join(controls),
            use_scene_range=False,
            frame_start=2,  # frame 1 is a T-pose
            frame_end=61,
            plants=False,
        )
        assert result == {"FINISHED"}
        bend_lattice(_latest_lattice(bpy), np.random.default_rng(7), amount=0.3)
        return _latest_lattice(bpy)

    fast, stepped, report = _bake_both_ways(bpy, make_lattice, BakeSettings(mode="ALL_FRAMES"))
    _assert_same_bakes(fast, stepped, _size(bpy))
    assert set(report.captured.values()) == {"F-curves"}
