"""The bake that keeps the animator's keys, its fallbacks, revert, safety, and simplify."""

import numpy as np
import pytest
from conftest import ROOT
from scenes import (
    RIGIFY_CONTROLS,
    armature_in_edit_mode,
    assert_bake_matches_warp,
    assert_same_snapshot,
    bend_lattice,
    control_fcurves,
    fail_write_at,
    fcurve_snapshot,
    keyed_empty,
    world_errors,
)

from spacewarp_addon.scene.blender.actions import channelbag, key_values
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

pytestmark = pytest.mark.blender

CYCLE_CONTROLS = RIGIFY_CONTROLS
#: World distance allowed by the default 1 mm per-channel location tolerance.
LOCATION_BOUND = 1e-3 * np.sqrt(3) * 1.01


def _every_key(bag) -> dict:
    """{(data_path, index): every attribute of every key} of a channelbag."""
    from spacewarp_addon.scene.blender.actions import read_keys

    return {(fc.data_path, fc.array_index): read_keys(fc) for fc in bag.fcurves}


def _assert_same_keys(after: dict, before: dict) -> None:
    assert after.keys() == before.keys()
    for key, keys in before.items():
        for name, values in keys.items():
            np.testing.assert_array_equal(after[key][name], values, err_msg=f"{key} {name}")


def _build(bpy, controls, **options):
    assert bpy.ops.spacewarp.build_lattice(controls=";".join(controls), **options) == {"FINISHED"}
    return [ob for ob in bpy.data.objects if ob.type == "LATTICE" and ob.spacewarp.is_warp][-1]


def _keys(curves):
    return {key: key_values(fc) for key, fc in curves.items()}


def test_keep_keys_on_a_hand_keyed_cycle(rigify_cycle):
    import bpy

    rig = rigify_cycle
    curves = control_fcurves(rig, CYCLE_CONTROLS)
    before = _keys(curves)
    lattice = _build(bpy, [f"rig:{n}" for n in CYCLE_CONTROLS])
    bend_lattice(lattice, np.random.default_rng(20), amount=0.15)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}  # KEEP_KEYS, REFINE
    after = _keys(control_fcurves(rig, CYCLE_CONTROLS))
    changed = 0
    for key, keys in before.items():
        np.testing.assert_array_equal(after[key][:, 0], keys[:, 0])  # same frames, no new key
        changed += not np.allclose(after[key][:, 1], keys[:, 1], atol=1e-6)
        # A cycle stays a cycle.
        assert after[key][0, 1] == pytest.approx(after[key][-1, 1], abs=1e-6)
        assert curves[key].modifiers[0].type == "CYCLES"
    assert changed > 0
    position, rotation = world_errors(bpy, lattice)
    # The location tolerance holds per channel: a world distance of up to sqrt(3) of it.
    assert position.max() <= LOCATION_BOUND
    assert rotation.max() <= 0.1 * 1.05
    report = lattice.spacewarp.report
    assert "fell back" not in report


def test_sharp_deformation_falls_back_and_both_fallbacks_meet_the_tolerance(rigify_cycle):
    import bpy

    rig = rigify_cycle
    source_frames = {k: v[:, 0] for k, v in _keys(control_fcurves(rig, CYCLE_CONTROLS)).items()}
    lattice = _build(
        bpy, [f"rig:{n}" for n in CYCLE_CONTROLS], resolution=(10, 10, 10), interpolation="BSPLINE"
    )
    rest = kernel_lattice(lattice)
    offsets = np.zeros(rest.points.shape)
    offsets[4:6, :2, :2] = [0.8, -0.8, 0.8] * rest.box_size / 9  # a sharp bump under the feet
    write_points(lattice, rest.with_displacements(offsets))
    total = {}
    for fallback in ("REFINE", "CHANNEL"):
        assert bpy.ops.spacewarp.bake(lattice=lattice.name, fallback=fallback) == {"FINISHED"}
        report = lattice.spacewarp.report
        method = fallback.lower()
        assert "rig:foot_ik.L: keys" in report and f"location[0]: {method}" in report
        position, rotation = world_errors(bpy, lattice)
        assert position.max() <= LOCATION_BOUND, fallback
        assert rotation.max() <= 0.1 * 1.05, fallback
        curves = control_fcurves(rig, CYCLE_CONTROLS)
        total[fallback] = sum(len(fc.keyframe_points) for fc in curves.values())
        for key, fcurve in curves.items():
            keys = key_values(fcurve)
            assert keys[0, 1] == pytest.approx(keys[-1, 1], abs=1e-6), key  # still a cycle
        if fallback == "REFINE":
            # Every one of the animator's keys is still there, where it was.
            for key, frames in source_frames.items():
                assert np.isin(frames, key_values(curves[key])[:, 0]).all(), key
    # Both keep the channels light (measured: REFINE needs a few keys more than a
    # free simplify, since it must keep the animator's keys).
    assert total["REFINE"] <= 1.15 * total["CHANNEL"]
    assert total["CHANNEL"] < 0.5 * 49 * len(source_frames)


def test_undeformed_lattice_changes_no_value_handle_or_count(rigify_cycle):
    import bpy

    rig = rigify_cycle
    bag = channelbag(rig, create=False)
    before = _every_key(bag)
    lattice = _build(bpy, [f"rig:{n}" for n in CYCLE_CONTROLS])
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    _assert_same_keys(_every_key(bag), before)


def _twist(lattice_ob, turns_degrees):
    """Turn each slice of the lattice along its first axis about that axis,
    progressively from 0 to ``turns_degrees``: a control travelling along it
    turns by that much over the range."""
    rest = kernel_lattice(lattice_ob)
    points = rest.rest_points.copy()
    center = rest.box_center
    axis = rest.matrix_world[:3, 0] / np.linalg.norm(rest.matrix_world[:3, 0])
    count = rest.resolution[0]
    for i in range(count):
        angle = np.radians(turns_degrees) * i / (count - 1)
        c, s = np.cos(angle), np.sin(angle)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rotation = np.eye(3) + s * k + (1 - c) * k @ k
        points[i] = (points[i] - center) @ rotation.T + center
    write_points(lattice_ob, rest.with_points(points))


def _twisted_props(bpy, orders):
    """Empties moving along X over frames 1 to 60, one per rotation order, keyed
    every 20 frames, in a lattice twisted by 270 degrees along them."""
    bpy.context.scene.frame_end = 60
    names = []
    for order in orders:
        rotation = (1.0, 0.0, 0.0, 0.0) if order == "QUATERNION" else (0.1, 0.2, 0.3)
        keys = [(f, (f / 10.0, 0.0, 0.0), rotation) for f in (1, 20, 40, 60)]
        keyed_empty(bpy, f"Prop{order}", keys, order)
        names.append(f"Prop{order}")
    lattice = _build(bpy, names, resolution=(8, 3, 3), padding=0.3)
    _twist(lattice, 270.0)
    return names, lattice


@pytest.mark.parametrize("mode", ["KEEP_KEYS", "ALL_FRAMES"])
def test_no_flips_through_a_turn_of_more_than_180_degrees(empty_scene, mode):
    import bpy

    names, lattice = _twisted_props(bpy, ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "QUATERNION"))
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode=mode) == {"FINISHED"}
    _, rotation = world_errors(bpy, lattice)
    assert rotation.max() <= 0.1 * 1.05
    for name in names:
        ob = bpy.data.objects[name]
        bag = channelbag(ob, create=False)
        path = "rotation_quaternion" if ob.rotation_mode == "QUATERNION" else "rotation_euler"
        values = np.array(
            [
                [bag.fcurves.find(path, index=i).evaluate(f) for f in range(1, 61)]
                for i in range(4 if path == "rotation_quaternion" else 3)
            ]
        )
        # No flip: the channel values move a little from frame to frame.
        assert np.abs(np.diff(values, axis=1)).max() < (0.3 if path.endswith("quaternion") else 0.5)


def test_whole_rotations_meet_the_tolerance_whatever_the_components_allow(
    empty_scene, monkeypatch, addon
):
    import sys

    import bpy

    # Per-component tolerances far too loose for the rotation they make: the
    # bake must still check and tighten the rotation as a whole.
    settings_class = sys.modules[addon.__name__ + ".scene.bake.curves"].BakeSettings
    component = settings_class.tolerance

    def loose(settings, name, index):
        scale = 20.0 if name.startswith("rotation") else 1.0
        return scale * component(settings, name, index)

    monkeypatch.setattr(settings_class, "tolerance", loose)
    _, lattice = _twisted_props(bpy, ("XYZ", "QUATERNION"))
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="KEEP_KEYS") == {"FINISHED"}
    _, rotation = world_errors(bpy, lattice)
    assert rotation.max() <= 0.1 * 1.05


def test_revert_after_one_and_several_bakes_gives_back_the_keys(rigify_cycle):
    import bpy

    rig = rigify_cycle
    bag = channelbag(rig, create=False)
    before = _every_key(bag)
    lattice = _build(bpy, [f"rig:{n}" for n in CYCLE_CONTROLS])
    for bakes in (1, 3):
        for seed in range(bakes):
            bend_lattice(lattice, np.random.default_rng(30 + seed), amount=0.3)
            mode = "ALL_FRAMES" if seed % 2 else "KEEP_KEYS"
            assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode=mode) == {"FINISHED"}
        assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
        _assert_same_keys(_every_key(bag), before)
    source = lattice.spacewarp.sources[0].source
    assert source.use_fake_user and source.name.endswith(".spacewarp_source")


def test_an_error_in_the_middle_of_a_bake_leaves_every_action_as_it_was(
    rigify_cycle, monkeypatch, addon
):
    import bpy

    rig = rigify_cycle
    before = fcurve_snapshot(rig)
    actions = sorted(a.name for a in bpy.data.actions)
    lattice = _build(bpy, [f"rig:{n}" for n in CYCLE_CONTROLS])
    bend_lattice(lattice, np.random.default_rng(40), amount=0.3)
    calls = fail_write_at(monkeypatch, addon, 3)
    with pytest.raises(RuntimeError, match="injected failure"):
        bpy.ops.spacewarp.bake(lattice=lattice.name)
    assert len(calls) == 3
    assert_same_snapshot(fcurve_snapshot(rig), before)
    assert sorted(a.name for a in bpy.data.actions) == actions
    assert len(lattice.spacewarp.sources) == 0


def _slopes(curve, frames, h=1e-5):
    """Derivative by differences, one-sided at the ends (the spline is flat beyond them)."""
    low = np.maximum(frames - h, frames[0])
    high = np.minimum(frames + h, frames[-1])
    return (curve(high) - curve(low)) / (high - low)


def test_simplify_finds_a_known_answer(empty_scene):
    import bpy

    from spacewarp_addon.kernel.curves import evaluate

    ob = bpy.data.objects.new("Dense", None)
    bpy.context.scene.collection.objects.link(ob)
    knots = np.array([1.0, 15.0, 40.0, 52.0, 80.0])
    values = np.array([0.0, 1.5, -0.5, 0.7, 0.2])
    slopes = np.array([0.1, 0.0, -0.05, 0.08, 0.0])
    frames = np.arange(1, 81)
    ob.animation_data_create()
    from spacewarp_addon.scene.blender import compat
    from spacewarp_addon.scene.blender.actions import channelbag as bag_of

    bag = bag_of(ob, create=True)
    fcurve = compat.ensure_fcurve(bag, "location", 0)
    # A key on every frame, its handles on the known spline: the dense curve is it.
    from spacewarp_addon.kernel.curves import HermiteCurve, fit

    dense = fit(
        knots, np.arange(1, 80.25, 0.25), evaluate(knots, values, slopes, np.arange(1, 80.25, 0.25))
    )
    exact = HermiteCurve(frames.astype(float), dense(frames), _slopes(dense, frames))
    from spacewarp_addon.scene.bake.simplify import write_curve

    write_curve(fcurve, exact, 1, 80)
    bpy.context.view_layer.objects.active = ob
    assert bpy.ops.spacewarp.simplify(scope="OBJECT", tolerance=1e-3) == {"FINISHED"}
    assert len(fcurve.keyframe_points) <= len(knots)
    got = np.array([fcurve.evaluate(f) for f in np.arange(1, 80.25, 0.25)])
    want = evaluate(knots, values, slopes, np.arange(1, 80.25, 0.25))
    assert np.abs(got - want).max() <= 1e-3


def test_simplify_meets_its_bound_on_a_mocap_clip(empty_scene):
    import bpy

    from spacewarp_addon.scene.bake.simplify import sample_frames

    bpy.ops.import_anim.bvh(filepath=str(ROOT / "tests" / "data" / "cmu_12_03_walk.bvh"))
    rig = bpy.context.active_object
    bag = channelbag(rig, create=False)
    curves = [fc for fc in bag.fcurves if "Hips" in fc.data_path or "LeftFoot" in fc.data_path]
    for fc in list(bag.fcurves):
        if fc not in curves:
            bag.fcurves.remove(fc)
    references = []
    for fc in curves:
        keys = key_values(fc)
        frames = sample_frames(keys[0, 0], keys[-1, 0])
        references.append((frames, np.array([fc.evaluate(f) for f in frames])))
    before = sum(len(fc.keyframe_points) for fc in curves)
    assert bpy.ops.spacewarp.simplify(scope="OBJECT", tolerance=0.01, rotation_tolerance=0.5) == {
        "FINISHED"
    }
    after = sum(len(fc.keyframe_points) for fc in curves)
    assert after < 0.3 * before
    for fc, (frames, reference) in zip(curves, references, strict=True):
        bound = (
            0.01 if fc.data_path == "location" or "location" in fc.data_path else np.radians(0.5)
        )
        error = np.abs(np.array([fc.evaluate(f) for f in frames]) - reference).max()
        assert error <= bound * (1 + 1e-3) + 1e-6, fc.data_path


def test_cancelling_a_bake_midway_restores_every_action(rigify_cycle, addon):
    """What Esc does in the modal bake: stop the steps, restore the sources and
    drop the copies this bake made."""
    import sys

    import bpy

    rig = rigify_cycle
    before = fcurve_snapshot(rig)
    lattice = _build(bpy, [f"rig:{n}" for n in CYCLE_CONTROLS])
    bend_lattice(lattice, np.random.default_rng(50), amount=0.3)
    session = sys.modules[addon.__name__ + ".scene.session"]
    bake = sys.modules[addon.__name__ + ".scene.bake.curves"]
    steps = session.start_bake(bpy.context, lattice, bake.BakeSettings())
    next(steps)
    next(steps)
    midway = fcurve_snapshot(rig)
    assert any(not np.array_equal(midway[k], before[k]) for k in before)  # half baked
    steps.close()  # what Esc does
    after = fcurve_snapshot(rig)
    for key, keys in before.items():
        np.testing.assert_array_equal(after[key], keys)
    assert not any(a.name.endswith(".spacewarp_source") for a in bpy.data.actions)


def test_keep_keys_on_mocap_sets_the_values_of_its_keys_on_every_frame(empty_scene):
    """A channel keyed on every frame (mocap) keeps its keys and gets the warped
    values at them: no handle fit, no key added (the half-frame reference is
    only a cubic through the same samples)."""
    import bpy

    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.session import bake

    bpy.ops.import_anim.bvh(filepath=str(ROOT / "tests" / "data" / "cmu_12_03_walk.bvh"))
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 2, 121
    lattice = _build(bpy, [f"{rig.name}:Hips"], plants=False)
    bend_lattice(lattice, np.random.default_rng(8), amount=0.3)
    bag = channelbag(rig, create=False)
    before = {(fc.data_path, fc.array_index): key_values(fc)[:, 0] for fc in bag.fcurves}
    report = bake(bpy.context, lattice, BakeSettings("KEEP_KEYS", "REFINE"))
    (hips,) = report.controls
    assert hips.channels and all(fit.method == "values" for fit in hips.channels)
    assert hips.keys_after == hips.keys_before
    for fc in bag.fcurves:
        np.testing.assert_array_equal(key_values(fc)[:, 0], before[(fc.data_path, fc.array_index)])
    assert report.curve_position_error <= 1e-3


def _follower_rig(bpy, constraint: str, rotate_leader: bool, **options):
    """An armature: ``leader`` (a control), ``mch`` that follows it through a
    ``constraint`` (a type, or several joined by "+", each with ``options``),
    ``follower`` (a control) parented to ``mch``; keyed over 40 frames."""
    ob, data = armature_in_edit_mode(bpy, "Follow")
    for name, head in (("leader", (0, 0, 1)), ("mch", (0, 0, 1)), ("follower", (0, 0.3, 1.2))):
        bone = data.edit_bones.new(name)
        bone.head, bone.tail = head, (head[0], head[1] + 0.3, head[2])
    data.edit_bones["follower"].parent = data.edit_bones["mch"]
    bpy.ops.object.mode_set(mode="OBJECT")
    for kind in constraint.split("+"):
        con = ob.pose.bones["mch"].constraints.new(kind)
        if kind == "ARMATURE":  # a parent switch: weighted targets
            for bone, weight in (("leader", 0.6), ("follower", 0.0)):
                target = con.targets.new()
                target.target, target.subtarget, target.weight = ob, bone, weight
        else:
            con.target, con.subtarget = ob, "leader"
        for key, value in options.items():
            if hasattr(con, key):
                setattr(con, key, value)
    rng = np.random.default_rng(12)
    for frame in (1, 20, 40):
        for name in ("leader", "follower"):
            pb = ob.pose.bones[name]
            pb.location = rng.normal(scale=0.3, size=3)
            pb.keyframe_insert("location", frame=frame)
            if name == "follower" or rotate_leader:
                q = np.array([1.0, *rng.normal(scale=0.3, size=3)])
                pb.rotation_quaternion = q / np.linalg.norm(q)
                pb.keyframe_insert("rotation_quaternion", frame=frame)
    return ob


@pytest.mark.parametrize(
    ("constraint", "rotate_leader", "passes"),
    [
        ("COPY_TRANSFORMS", True, 1),  # rigid in the source: predicted, no second pass
        ("COPY_LOCATION", True, 2),  # not rigid: the correction pass
        ("COPY_LOCATION", False, 2),  # rigid only because the leader never turns: caught
    ],
)
def test_followers_of_a_control_are_predicted_where_the_source_shows_how(
    empty_scene, constraint, rotate_leader, passes
):
    import bpy

    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.session import bake

    _follower_rig(bpy, constraint, rotate_leader)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    lattice = _build(bpy, ["Follow:leader", "Follow:follower"])
    bend_lattice(lattice, np.random.default_rng(13), amount=0.3)
    report = bake(bpy.context, lattice, BakeSettings("ALL_FRAMES"))
    assert report.passes == passes
    assert_bake_matches_warp(bpy, lattice)


@pytest.mark.parametrize(
    ("constraint", "options"),
    [
        ("COPY_TRANSFORMS", {"influence": 0.5}),  # Rigify's spine: half the chest
        ("COPY_TRANSFORMS", {"influence": 0.5, "owner_space": "LOCAL", "target_space": "LOCAL"}),
        ("COPY_ROTATION+COPY_SCALE", {"influence": 0.7, "use_make_uniform": True}),  # the neck
        ("ARMATURE", {"influence": 0.8}),  # Rigify's parent switches (knee targets)
    ],
)
def test_followers_below_blending_constraints_are_modeled_without_a_second_pass(
    empty_scene, constraint, options
):
    """Where the follower's parent blends the leader in (not rigidly), Blender's
    constraints are modeled from the leader's warped pose: one pass, and the
    result as exact as the correction pass makes it."""
    import bpy

    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.session import bake

    _follower_rig(bpy, constraint, True, **options)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    lattice = _build(bpy, ["Follow:leader", "Follow:follower"])
    bend_lattice(lattice, np.random.default_rng(13), amount=0.3)
    report = bake(bpy.context, lattice, BakeSettings("ALL_FRAMES"))
    assert report.passes == 1
    assert_bake_matches_warp(bpy, lattice)


def _turning_points(values, band):
    steps = np.diff(values)
    signs = np.sign(steps[np.abs(steps) > band])
    return int((signs[1:] != signs[:-1]).sum())


def test_refine_adds_no_turning_point_on_a_channel_whose_target_has_none(rigify_cycle, addon):
    """The hand-keyed walk bent sideways (an animator's smooth warp): evaluated at
    a tenth of a frame, the refitted location curves turn where the warped
    motion turns and nowhere else (the plain least-squares refit added 8
    turning points to the feet's sideways channels here)."""
    import sys

    import bpy

    from spacewarp_addon.scene.blender.actions import evaluate

    session = sys.modules[addon.__name__ + ".scene.session"]
    bake = sys.modules[addon.__name__ + ".scene.bake.curves"]
    lattice = _build(bpy, [f"rig:{n}" for n in CYCLE_CONTROLS])
    rest = kernel_lattice(lattice)
    grid, size = rest.rest_points, rest.box_size
    t = (grid[..., 1] - grid[..., 1].min()) / size[1]  # along the walk
    moved = grid.copy()
    moved[..., 0] += 0.3 * size[1] * (2 * t - 1) ** 2
    write_points(lattice, rest.with_displacements(moved - grid))
    warp = session.warp_of(bpy.context, lattice)
    wanted = {}
    for s in warp.controls:
        values = s.channels.components()
        for k, (path, index) in enumerate(s.channels.component_names()):
            wanted[(f'pose.bones["{s.ref.bone_name}"].{path}', index)] = values[:, k]
    tolerance = 1e-3
    session.bake(bpy.context, lattice, bake.BakeSettings("KEEP_KEYS", "REFINE", tolerance))
    scene = bpy.context.scene
    fine = np.arange(scene.frame_start, scene.frame_end + 1e-9, 0.1)
    band = 0.02 * tolerance  # the dead band: 2% of the tolerance
    added = {}
    for key, fcurve in control_fcurves(rigify_cycle, CYCLE_CONTROLS).items():
        if key in wanted and key[0].endswith(".location"):
            turns = _turning_points(evaluate(fcurve, fine), band / 10)
            added[key] = turns - _turning_points(wanted[key], band)
    assert len(added) >= 12
    assert sum(max(a, 0) for a in added.values()) == 0, added


def test_keep_keys_meets_the_tolerance_between_frames_against_the_motion_there(empty_scene):
    """Linear keys: the source has corners at its keys, which a cubic through
    its whole-frame samples rounds off. Fitted against the warp of the source
    evaluated at quarter frames, the written curves stay within the tolerance
    there too (fitted against that cubic they missed by 28 mm)."""
    import bpy

    from spacewarp_addon.kernel import warp_matrices
    from spacewarp_addon.scene.blender.actions import evaluate
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.capture.samples import capture

    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 31
    keys = [(1, (0, 0, 0)), (11, (2, 0.5, 0)), (21, (0.5, 2, 1)), (31, (2, 2, 0))]
    prop = keyed_empty(bpy, "Prop", [(f, loc, None) for f, loc in keys])
    bag = channelbag(prop, create=False)
    for fcurve in bag.fcurves:
        for key in fcurve.keyframe_points:
            key.interpolation = "LINEAR"
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    bend_lattice(lattice, np.random.default_rng(3), amount=0.35)
    quarters = np.sort(np.concatenate([np.arange(1, 31) + q for q in (0.25, 0.5, 0.75)]))
    source = capture(bpy.context, [ControlRef("Prop")], quarters).world_matrices()[:, 0]
    shape = kernel_lattice(lattice, interpolation=lattice.spacewarp.interpolation)
    wanted = warp_matrices(shape, source).matrices[:, :3, 3]  # the location channels there
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    played = np.stack(
        [evaluate(bag.fcurves.find("location", index=i), quarters) for i in range(3)], axis=1
    )
    assert np.abs(played - wanted).max() <= 1e-3  # the location tolerance, per channel
    assert "at frames and quarter frames" in lattice.spacewarp.report
