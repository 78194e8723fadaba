"""The kernel against Blender's own Lattice modifier, in real Blender (the bpy wheel)."""

import numpy as np
import pytest

from spacewarp_addon.kernel import deform
from spacewarp_addon.scene.lattice.lattice_object import (
    KERNEL_TO_BLENDER,
    kernel_lattice,
    write_points,
)

pytestmark = pytest.mark.blender

BLENDER_TYPES = ["LINEAR", "CARDINAL", "CATMULL_ROM", "BSPLINE"]


def _lattice_object(bpy, resolution, link_first=True):
    data = bpy.data.lattices.new("Warp")
    ob = bpy.data.objects.new("Warp", data)
    if link_first:
        bpy.context.scene.collection.objects.link(ob)
    # Resized before it has an object user, a datablock keeps unit spacing
    # (-1.5..1.5 for 4 points); with one it spans -0.5..0.5.
    data.points_u, data.points_v, data.points_w = resolution
    if not link_first:
        bpy.context.scene.collection.objects.link(ob)
    return ob


def _blender_deform(bpy, lattice_ob, points_world, target_matrix):
    """World positions of ``points_world`` (N, 3) after Blender's Lattice modifier,
    on a vertex-only mesh whose object has ``target_matrix``."""
    mesh = bpy.data.meshes.new("Probe")
    target = bpy.data.objects.new("Probe", mesh)
    bpy.context.scene.collection.objects.link(target)
    target.matrix_world = target_matrix.T.tolist()
    inverse = np.linalg.inv(target_matrix)
    local = points_world @ inverse[:3, :3].T + inverse[:3, 3]
    mesh.vertices.add(len(local))
    mesh.vertices.foreach_set("co", local.astype(np.float32).ravel())
    modifier = target.modifiers.new("Lattice", "LATTICE")
    modifier.object = lattice_ob
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = target.evaluated_get(depsgraph)
    out = np.empty(len(local) * 3, dtype=np.float32)
    evaluated.data.vertices.foreach_get("co", out)
    matrix = np.array(evaluated.matrix_world)
    return out.reshape(-1, 3).astype(float) @ matrix[:3, :3].T + matrix[:3, 3], depsgraph


def _random_transform(rng, scale=(0.5, 2.0)):
    from lattice_cases import random_rotation

    m = np.eye(4)
    m[:3, :3] = random_rotation(rng) * rng.uniform(*scale, size=3)
    m[:3, 3] = rng.normal(size=3)
    return m


@pytest.mark.parametrize("interpolation", BLENDER_TYPES)
@pytest.mark.parametrize(
    ("resolution", "link_first"), [((4, 4, 4), True), ((3, 5, 4), False), ((2, 6, 3), True)]
)
def test_kernel_matches_blender_lattice_modifier(
    empty_scene, interpolation, resolution, link_first
):
    import bpy

    rng = np.random.default_rng(abs(hash((interpolation, resolution))) % 2**32)
    ob = _lattice_object(bpy, resolution, link_first)
    for axis in "uvw":
        setattr(ob.data, f"interpolation_type_{axis}", KERNEL_TO_BLENDER[interpolation])
    ob.matrix_world = _random_transform(rng).T.tolist()
    bpy.context.view_layer.update()

    # Random control points: the kernel's world points written back as co_deform.
    rest = kernel_lattice(ob)
    cell = (rest.box_size / (np.array(resolution) - 1)).min()
    write_points(ob, rest.with_displacements(rng.normal(scale=0.25 * cell, size=rest.points.shape)))

    lattice_probe = kernel_lattice(ob)
    points = _points_inside_and_outside(rng, lattice_probe, 3000)
    blender, depsgraph = _blender_deform(bpy, ob, points, _random_transform(rng))
    lattice = kernel_lattice(ob, depsgraph)
    assert lattice.interpolation == (interpolation,) * 3
    outside = lattice.outside_distance(points) > 0
    assert 0.2 < outside.mean() < 0.8
    assert np.abs(blender - points).max() > 0.05 * cell, "the modifier really deforms"
    error = np.abs(deform(lattice, points) - blender).max()
    assert error <= 1e-5 * lattice.diagonal


def _points_inside_and_outside(rng, lattice, n):
    """Half the points inside the box, half spread up to 60% of it beyond the faces."""
    u = np.concatenate(
        [rng.uniform(0.0, 1.0, size=(n // 2, 3)), rng.uniform(-0.6, 1.6, size=(n - n // 2, 3))]
    )
    local = lattice.grid_start + u * lattice.box_extent_local
    m = lattice.matrix_world
    return local @ m[:3, :3].T + m[:3, 3]


def test_mixed_types_per_axis_match_blender(empty_scene):
    import bpy

    rng = np.random.default_rng(30)
    ob = _lattice_object(bpy, (4, 3, 5))
    ob.data.interpolation_type_u = "KEY_LINEAR"
    ob.data.interpolation_type_v = "KEY_CARDINAL"
    ob.data.interpolation_type_w = "KEY_BSPLINE"
    rest = kernel_lattice(ob)
    write_points(ob, rest.with_displacements(rng.normal(scale=0.08, size=rest.points.shape)))
    points = _points_inside_and_outside(rng, rest, 2000)
    blender, depsgraph = _blender_deform(bpy, ob, points, np.eye(4))
    lattice = kernel_lattice(ob, depsgraph)
    assert lattice.interpolation == ("LINEAR", "CARDINAL", "BSPLINE")
    assert np.abs(deform(lattice, points) - blender).max() <= 1e-5 * lattice.diagonal


def test_undeformed_blender_lattice_is_identity_in_both(empty_scene):
    import bpy

    rng = np.random.default_rng(31)
    ob = _lattice_object(bpy, (4, 4, 4), link_first=False)
    ob.matrix_world = _random_transform(rng).T.tolist()
    bpy.context.view_layer.update()
    lattice = kernel_lattice(ob)
    points = _points_inside_and_outside(rng, lattice, 500)
    blender, _ = _blender_deform(bpy, ob, points, np.eye(4))
    np.testing.assert_allclose(deform(lattice, points), points, atol=1e-12)
    np.testing.assert_allclose(blender, points, atol=1e-5 * lattice.diagonal)


def test_kernel_lattice_refuses_a_single_point_axis(empty_scene):
    import bpy

    ob = _lattice_object(bpy, (1, 4, 4))
    with pytest.raises(ValueError, match="at least 2"):
        kernel_lattice(ob)
