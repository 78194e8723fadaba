"""Bone parent transforms and channel conversions against Blender's own pose evaluation."""

import numpy as np
import pytest
from scenes import armature_in_edit_mode

from spacewarp_addon.kernel.channels import (
    INHERIT_SCALE_MODES,
    ROTATION_MODES,
    BoneRest,
    ChainTargets,
    Channels,
    basis_to_pose,
    compose_basis,
    decompose_basis,
    parent_transform,
    pose_to_basis,
    solve_chain,
)
from spacewarp_addon.kernel.rotation import EULER_ORDERS, euler_to_matrix

pytestmark = pytest.mark.blender


def _armature(bpy, settings):
    """A chain root -> b1 -> b2 ... with per-bone (inherit_rotation, inherit_scale,
    local_location, connected); returns the armature object."""
    ob, data = armature_in_edit_mode(bpy, "Chain")
    rng = np.random.default_rng(len(settings))
    previous = None
    head = np.zeros(3)
    for i, (inherit_rotation, inherit_scale, local_location, connected) in enumerate(settings):
        eb = data.edit_bones.new(f"b{i}")
        eb.head = head if (connected and previous) else head + rng.normal(scale=0.3, size=3)
        eb.tail = np.asarray(eb.head) + rng.normal(size=3)
        eb.roll = rng.uniform(-3, 3)
        if previous is not None:
            eb.parent = previous
            eb.use_connect = connected
        eb.use_inherit_rotation = inherit_rotation
        eb.inherit_scale = inherit_scale
        eb.use_local_location = local_location
        previous = eb
        head = np.asarray(eb.tail)
    bpy.ops.object.mode_set(mode="OBJECT")
    return ob


def _random_channels(rng, n):
    q = rng.normal(size=(n, 4))
    return (
        rng.normal(scale=0.5, size=(n, 3)),
        q / np.linalg.norm(q, axis=1)[:, None],
        rng.uniform(0.6, 1.6, size=(n, 3)),
    )


def _pose_read(bpy, ob):
    n = len(ob.pose.bones)
    flat = np.empty(n * 16, dtype=np.float32)
    ob.pose.bones.foreach_get("matrix", flat)
    return flat.reshape(n, 4, 4).transpose(0, 2, 1).astype(float)


def _rests(ob):
    bones = ob.data.bones
    index = {b.name: i for i, b in enumerate(bones)}
    return [
        BoneRest(
            np.array(b.matrix_local),
            index[b.parent.name] if b.parent else -1,
            b.use_inherit_rotation,
            b.inherit_scale,
            b.use_local_location,
        )
        for b in bones
    ]


CASES = [
    (rot, scale, local, False)
    for rot in (True, False)
    for scale in INHERIT_SCALE_MODES
    for local in (True, False)
]


@pytest.mark.parametrize(
    ("inherit_rotation", "inherit_scale", "local_location", "connected"), CASES
)
def test_parent_transform_reproduces_blender_pose(
    empty_scene, inherit_rotation, inherit_scale, local_location, connected
):
    import bpy

    settings = [(True, "FULL", True, False), (True, "FULL", True, False)]
    settings.append((inherit_rotation, inherit_scale, local_location, connected))
    ob = _armature(bpy, settings)
    rng = np.random.default_rng(7)
    loc, quat, scale = _random_channels(rng, 3)
    # Uniform scale on the parents: Blender's shear handling is not modelled.
    scale[:2] = scale[:2, :1]
    for pb, l, q, s in zip(ob.pose.bones, loc, quat, scale, strict=True):
        pb.rotation_mode = "QUATERNION"
        pb.location, pb.rotation_quaternion, pb.scale = l, q, s
    bpy.context.view_layer.update()
    blender_pose = _pose_read(bpy, ob)
    rests = _rests(ob)
    basis = compose_basis(Channels(loc, quat, scale, "QUATERNION"))
    poses = []
    for i, rest in enumerate(rests):
        parent = rest.parent
        t = parent_transform(
            rest,
            rests[parent].matrix_local if parent >= 0 else None,
            poses[parent][None] if parent >= 0 else None,
            1,
        )
        poses.append(basis_to_pose(t, basis[i : i + 1])[0])
        np.testing.assert_allclose(pose_to_basis(t, poses[i][None])[0], basis[i], atol=1e-7)
    np.testing.assert_allclose(np.array(poses), blender_pose, atol=2e-5)


@pytest.mark.parametrize("mode", ROTATION_MODES)
def test_decompose_gives_blender_channels_that_rebuild_the_basis(empty_scene, mode):
    import bpy

    ob = bpy.data.objects.new("E", None)
    bpy.context.scene.collection.objects.link(ob)
    ob.rotation_mode = mode
    rng = np.random.default_rng(3)
    loc, quat, scale = _random_channels(rng, 40)
    channels = Channels(loc, quat, scale, "QUATERNION")
    basis = compose_basis(channels)
    reference = {"QUATERNION": [1, 0, 0, 0], "AXIS_ANGLE": [0, 0, 1, 0]}.get(mode, [0, 0, 0])
    out = decompose_basis(basis, mode, np.array(reference, float))
    np.testing.assert_allclose(compose_basis(out), basis, atol=1e-12)
    # Blender agrees: set the channels, read matrix_basis back.
    for f in range(0, 40, 7):
        ob.location = out.location[f]
        ob.scale = out.scale[f]
        if mode == "QUATERNION":
            ob.rotation_quaternion = out.rotation[f]
        elif mode == "AXIS_ANGLE":
            ob.rotation_axis_angle = out.rotation[f]
        else:
            ob.rotation_euler = out.rotation[f]
        np.testing.assert_allclose(np.array(ob.matrix_basis), basis[f], atol=1e-5)


def test_solve_chain_hits_targets_and_carries_children():
    rng = np.random.default_rng(4)
    rests = [
        BoneRest(np.eye(4)),
        BoneRest(np.array([[1, 0, 0, 0], [0, 1, 0, 1.0], [0, 0, 1, 0], [0, 0, 0, 1]]), 0),
        BoneRest(np.array([[0, -1, 0, 0], [1, 0, 0, 2.0], [0, 0, 1, 0], [0, 0, 0, 1]]), 1),
    ]
    frames = 5
    loc, quat, scale = _random_channels(rng, frames * 3)
    basis = compose_basis(Channels(loc, quat, np.ones_like(scale), "QUATERNION")).reshape(
        frames, 3, 4, 4
    )
    old = np.empty_like(basis)
    for i, rest in enumerate(rests):
        parent = rest.parent
        t = parent_transform(
            rest,
            rests[parent].matrix_local if parent >= 0 else None,
            old[:, parent] if parent >= 0 else None,
            frames,
        )
        old[:, i] = basis_to_pose(t, basis[:, i])
    target = old[:, 1].copy()
    target[:, :3, 3] += [0.5, -0.2, 0.1]
    new_pose, new_basis = solve_chain(rests, old, ChainTargets.of({1: target}))
    np.testing.assert_allclose(new_pose[:, 1], target, atol=1e-12)
    np.testing.assert_array_equal(new_pose[:, 0], old[:, 0])  # the parent does not move
    assert np.isnan(new_basis[:, 0]).all()  # ... so its basis is not even computed
    np.testing.assert_allclose(new_basis[:, 2], basis[:, 2], atol=1e-12)  # child keeps channels
    np.testing.assert_allclose(
        new_pose[:, 2, :3, 3] - old[:, 2, :3, 3], [[0.5, -0.2, 0.1]] * 5, atol=1e-12
    )


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_euler_sequence_never_flips(order):
    from spacewarp_addon.kernel.rotation import euler_sequence

    # A turn of 720 degrees about a tilted axis, 2 degrees per frame.
    angles = np.radians(np.arange(0, 720, 2.0))
    axis = np.array([0.3, 0.9, -0.3])
    axis /= np.linalg.norm(axis)
    from spacewarp_addon.kernel.rotation import axis_angle_to_matrix

    rot = axis_angle_to_matrix(np.column_stack([angles, np.tile(axis, (len(angles), 1))]))
    euler = euler_sequence(rot[:, None], order, np.zeros((1, 3)))[:, 0]
    np.testing.assert_allclose(euler_to_matrix(euler, order), rot, atol=1e-12)
    assert np.abs(np.diff(euler, axis=0)).max() < np.radians(15)


def test_one_batch_of_siblings_with_every_inherit_setting_reproduces_blender(empty_scene):
    """Siblings of every inherit setting under one parent are one batch of the
    chain solve; each one's pose is Blender's."""
    import bpy

    from spacewarp_addon.kernel.channels import BoneGroup, with_offsets

    ob, data = armature_in_edit_mode(bpy, "Fan")
    rng = np.random.default_rng(11)
    hub = data.edit_bones.new("hub")
    hub.head, hub.tail, hub.roll = (0, 0, 0), (0.2, 0.3, 1.0), 0.4
    for i, (rot, scale, local, _) in enumerate(CASES):
        eb = data.edit_bones.new(f"s{i}")
        eb.head = rng.normal(size=3)
        eb.tail = np.asarray(eb.head) + rng.normal(size=3)
        eb.roll = rng.uniform(-3, 3)
        eb.parent = hub
        eb.use_inherit_rotation, eb.inherit_scale, eb.use_local_location = rot, scale, local
    bpy.ops.object.mode_set(mode="OBJECT")
    loc, quat, scale = _random_channels(rng, len(ob.pose.bones))
    scale[0] = scale[0, 0]  # a uniformly scaled parent: Blender's shear handling is not modelled
    for pb, l, q, s in zip(ob.pose.bones, loc, quat, scale, strict=True):
        pb.rotation_mode = "QUATERNION"
        pb.location, pb.rotation_quaternion, pb.scale = l, q, s
    bpy.context.view_layer.update()
    blender = _pose_read(bpy, ob)
    rests = with_offsets(_rests(ob))
    siblings = list(range(1, len(rests)))
    group = BoneGroup.of(rests, siblings)
    assert (
        len(
            {(b.use_inherit_rotation, b.inherit_scale, b.use_local_location) for b in ob.data.bones}
        )
        > 20
    )
    basis = compose_basis(Channels(loc, quat, scale, "QUATERNION"))
    transform = group.transforms(blender[None], 1)
    poses = basis_to_pose(transform, basis[None, siblings])[0]
    np.testing.assert_allclose(poses, blender[siblings], atol=2e-5)
    # And back: the chain solve moves the hub and every sibling keeps its channels.
    target = blender[0].copy()
    target[:3, 3] += (0.3, -0.1, 0.2)
    new_pose, new_basis = solve_chain(rests, blender[None], ChainTargets.of({0: target[None]}))
    np.testing.assert_allclose(new_basis[0, siblings], basis[siblings], atol=2e-5)
    moved = group.transforms(new_pose, 1)
    np.testing.assert_allclose(
        new_pose[0, siblings], basis_to_pose(moved, new_basis[:, siblings])[0], atol=1e-9
    )


def test_targets_below_fully_inheriting_followers_reproduce_blender(empty_scene):
    """Bones that only follow their parents through full inheritance ride on
    the nearest ancestor that moves otherwise; targeted bones below them (and
    below a follower that drops its parent's scale) still hit their targets
    when Blender evaluates the solved channels, and every follower keeps its own."""
    import bpy

    from spacewarp_addon.kernel.channels import with_offsets

    # b0 root, b1 targeted, b2 b3 full followers, b4 targeted, b5 follower
    # without inherited scale, b6 full follower, b7 targeted.
    settings = [(True, "FULL", True, False)] * 8
    settings[5] = (True, "NONE", True, False)
    ob = _armature(bpy, settings)
    rng = np.random.default_rng(21)
    loc, quat, scale = _random_channels(rng, len(ob.pose.bones))
    scale[:] = scale[:, :1]  # uniform: Blender's shear handling is not modelled
    for pb, l, q, s in zip(ob.pose.bones, loc, quat, scale, strict=True):
        pb.rotation_mode = "QUATERNION"
        pb.location, pb.rotation_quaternion, pb.scale = l, q, s
    bpy.context.view_layer.update()
    old = _pose_read(bpy, ob)[None].astype(float)
    rests = with_offsets(_rests(ob))
    targeted = [1, 4, 7]
    targets = {}
    for b in targeted:
        target = old[:, b].copy()
        target[:, :3, :3] = (
            euler_to_matrix(rng.normal(scale=0.4, size=(1, 3)), "XYZ") @ (target[:, :3, :3])
        )
        target[:, :3, 3] += rng.normal(scale=0.3, size=3)
        targets[b] = target
    new_pose, new_basis = solve_chain(rests, old, ChainTargets.of(targets))
    old_basis = compose_basis(Channels(loc, quat, scale, "QUATERNION"))
    for b in (2, 3, 5, 6):
        np.testing.assert_allclose(new_basis[0, b], old_basis[b], atol=2e-5)
    # Blender, given the solved channels, puts every bone where the solve says.
    for b in targeted:
        channels = decompose_basis(new_basis[:, b], "QUATERNION", quat[b])
        pb = ob.pose.bones[b]
        pb.location = channels.location[0]
        pb.rotation_quaternion = channels.rotation[0]
        pb.scale = channels.scale[0]
    bpy.context.view_layer.update()
    evaluated = _pose_read(bpy, ob)
    np.testing.assert_allclose(evaluated[1:], new_pose[0, 1:], atol=5e-5)
    for b in targeted:
        np.testing.assert_allclose(evaluated[b], targets[b][0], atol=5e-5)
    # Asked for no poses, the chain gives the targeted bones the same bases (b4
    # and b7 read the riders b3 and b6, which still move) and riders no bases.
    _, lean = solve_chain(rests, old, ChainTargets.of(targets), poses_of=frozenset())
    np.testing.assert_array_equal(lean[:, targeted], new_basis[:, targeted])
    assert np.isnan(lean[:, [2, 3, 6]]).all()
    np.testing.assert_array_equal(lean[:, 5], new_basis[:, 5])  # a batch's follower
