"""Blender lattice objects to kernel lattices and back."""

from __future__ import annotations

from collections.abc import Sequence

import bpy

import numpy as np

from ...kernel import Lattice
from ...kernel.errors import InputError
from ...kernel.lattice import rest_grid
from ..blender.frames import evaluating_only, set_frame

#: Blender's lattice interpolation enum items to kernel names.
BLENDER_TO_KERNEL = {
    "KEY_LINEAR": "LINEAR",
    "KEY_CARDINAL": "CARDINAL",
    "KEY_CATMULL_ROM": "CATMULL_ROM",
    "KEY_BSPLINE": "BSPLINE",
}
KERNEL_TO_BLENDER = {v: k for k, v in BLENDER_TO_KERNEL.items()}


def point_array(
    points: bpy.types.bpy_prop_collection, attribute: str, shape: Sequence[int]
) -> np.ndarray:
    """(l, m, n, 3) array of a lattice point attribute (Blender orders u fastest)."""
    flat = np.empty(len(points) * 3, dtype=np.float32)
    points.foreach_get(attribute, flat)
    l, m, n = shape
    return flat.astype(float).reshape(n, m, l, 3).transpose(2, 1, 0, 3)


def _grid_from_rest(rest_local: np.ndarray):
    """Grid start and step (3,) of a rest grid (l, m, n, 3), lattice-local."""
    start = rest_local[0, 0, 0].copy()
    corner = rest_local[-1, -1, -1]
    counts = np.array(rest_local.shape[:3]) - 1.0
    return start, (corner - start) / counts


def warp_options(settings: bpy.types.PropertyGroup) -> dict:
    """``kernel_lattice`` options of a Spacewarp lattice's settings: how it
    interpolates and what it does outside its box. Every evaluation of its warp
    (bake, preview, overlays, warnings) uses them."""
    return {
        "interpolation": settings.interpolation,
        "outside": settings.outside,
        "falloff": settings.falloff,
    }


def kernel_lattice(
    lattice_object: bpy.types.Object,
    depsgraph: bpy.types.Depsgraph | None = None,
    interpolation: str | Sequence[str] | None = None,
    rest: np.ndarray | None = None,
    **options,
) -> Lattice:
    """The kernel lattice of a Blender lattice object, as Blender evaluates it.

    With a ``depsgraph`` the evaluated object is read (animated points, shape
    keys, hooks and the object's own animation at the current frame). The
    interpolation defaults to the lattice data's own per-axis types; pass a
    kernel name (e.g. ``'BEZIER'``) to override it.
    """
    ob = lattice_object.evaluated_get(depsgraph) if depsgraph is not None else lattice_object
    data = ob.data
    shape = (data.points_u, data.points_v, data.points_w)
    if min(shape) < 2:
        raise InputError(
            f"lattice '{lattice_object.name}' has {shape[0]} x {shape[1]} x {shape[2]} points: "
            "Spacewarp needs at least 2 along each axis"
        )
    if rest is None or rest.shape[:3] != shape:
        rest = point_array(data.points, "co", shape)
    deformed = point_array(data.points, "co_deform", shape)
    matrix = np.array(ob.matrix_world, dtype=float)
    start, step = _grid_from_rest(rest)
    if interpolation is None:
        interpolation = tuple(
            BLENDER_TO_KERNEL[getattr(data, f"interpolation_type_{a}")] for a in "uvw"
        )
    # Offsets from each point's own rest position: an undeformed lattice is then
    # exactly the identity, though ``co`` and the uniform grid differ by float32 ulps.
    rest_world = rest_grid(matrix, start, step, shape)
    world = rest_world + (deformed - rest) @ matrix[:3, :3].T
    return Lattice(matrix, start, step, world, interpolation, **options)


def write_points(lattice_object: bpy.types.Object, lattice: Lattice) -> None:
    """Set the Blender lattice's ``co_deform`` to the kernel lattice's control points.

    The kernel lattice must share the object's resolution; its points are
    brought into the object's local space through its current world matrix.
    """
    data = lattice_object.data
    shape = (data.points_u, data.points_v, data.points_w)
    if shape != lattice.resolution:
        raise ValueError(
            f"resolution mismatch: object has {shape}, lattice has {lattice.resolution}"
        )
    inverse = np.linalg.inv(np.array(lattice_object.matrix_world, dtype=float))
    local = lattice.points @ inverse[:3, :3].T + inverse[:3, 3]
    flat = local.transpose(2, 1, 0, 3).reshape(-1).astype(np.float32)
    data.points.foreach_set("co_deform", flat)
    data.update_tag()


def create_lattice_object(
    collection: bpy.types.Collection, lattice: Lattice, name: str = "Spacewarp"
) -> bpy.types.Object:
    """A new Blender lattice object with the kernel lattice's box, resolution,
    points and (for Blender's types) interpolation, linked into ``collection``."""
    data = bpy.data.lattices.new(name)
    ob = bpy.data.objects.new(name, data)
    collection.objects.link(ob)
    # Resized with its object, the rest grid spans -0.5..0.5 like a lattice added
    # from the UI; the kernel reads it back from ``co`` in any case.
    data.points_u, data.points_v, data.points_w = lattice.resolution
    for axis, kind in zip("uvw", lattice.interpolation, strict=True):
        if kind in KERNEL_TO_BLENDER:
            setattr(data, f"interpolation_type_{axis}", KERNEL_TO_BLENDER[kind])
    local = np.eye(4)
    local[:3, :3] = np.diag(lattice.box_extent_local)
    local[:3, 3] = lattice.grid_start + lattice.box_extent_local / 2.0
    # A box with extent e centred at c maps the UI grid (-0.5..0.5) onto itself.
    ob.matrix_world = (lattice.matrix_world @ local).T.tolist()
    ob.show_in_front = True
    return ob


def is_spacewarp_lattice(ob: bpy.types.Object) -> bool:
    """Whether ``ob`` is a lattice object that Spacewarp built (or adopted); its
    captured motion is under ``SAMPLES_KEY``."""
    return ob is not None and ob.type == "LATTICE" and ob.spacewarp.is_warp


def lattice_of_selection(context: bpy.types.Context) -> bpy.types.Object | None:
    """The Spacewarp lattice of the selected controls (pose bones, objects) or,
    failing that, of the active object: the one holding most of them, the
    latest built on a tie; None when no lattice warps any of them. What Bake
    and Revert use in Pose Mode right after Build, with no lattice named."""
    selected = {(pb.id_data.name, pb.name) for pb in context.selected_pose_bones or ()}
    selected |= {(ob.name, "") for ob in context.selected_objects or ()}
    active = context.active_object
    best, best_score = None, (0, False)
    for ob in sorted(context.scene.objects, key=lambda o: o.name):
        if not is_spacewarp_lattice(ob):
            continue
        controls = {(c.target.name, c.bone) for c in ob.spacewarp.controls if c.target}
        score = (
            len(controls & selected),
            any(name == getattr(active, "name", None) for name, _ in controls),
        )
        if score > (0, False) and score >= best_score:
            best, best_score = ob, score
    return best


def select_points_of_cells(ob: bpy.types.Object, cell_mask: np.ndarray) -> None:
    """Select the corner points of every cell in ``cell_mask`` (l-1, m-1, n-1)
    of lattice object ``ob`` and deselect the others, in Edit Mode too."""
    data = ob.data
    shape = (data.points_u, data.points_v, data.points_w)
    selected = np.zeros(shape, dtype=bool)
    for di in (0, 1):
        for dj in (0, 1):
            for dk in (0, 1):
                selected[
                    di : shape[0] - 1 + di, dj : shape[1] - 1 + dj, dk : shape[2] - 1 + dk
                ] |= cell_mask
    flat = selected.transpose(2, 1, 0).reshape(-1)
    editing = ob.mode == "EDIT"
    if editing:
        # Edit mode works on its own copy of the points: write to the data, then reload it.
        bpy.ops.object.mode_set(mode="OBJECT")
    data.points.foreach_set("select", flat)
    if editing:
        bpy.ops.object.mode_set(mode="EDIT")


def is_animated(lattice_object: bpy.types.Object) -> bool:
    """Whether the lattice can differ from frame to frame (animation, drivers,
    shape keys, hooks, constraints or a parent)."""
    data = lattice_object.data
    key = data.shape_keys
    return any(
        (
            lattice_object.animation_data is not None,
            data.animation_data is not None,
            key is not None,
            lattice_object.parent is not None,
            len(lattice_object.constraints) > 0,
            len(lattice_object.modifiers) > 0,
        )
    )


def lattices_at(
    context: bpy.types.Context,
    lattice_object: bpy.types.Object,
    frames: Sequence[float] | np.ndarray,
    **options,
) -> list[Lattice]:
    """The kernel lattice as Blender evaluates it at each of ``frames``; a single
    one when the lattice is not animated."""
    if not is_animated(lattice_object):
        return [kernel_lattice(lattice_object, context.evaluated_depsgraph_get(), **options)]
    scene = context.scene
    out = []
    with evaluating_only(scene, [lattice_object]):
        for frame in frames:
            set_frame(scene, frame)
            out.append(kernel_lattice(lattice_object, context.evaluated_depsgraph_get(), **options))
    return out
