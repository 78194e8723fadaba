"""Follow Path: a motion laid along a curve as Blender's Curve modifier bends a
mesh. The lattice is laid along the travel (``kernel.paths``), bent to carry it,
and solved with pins along the path (``pins``) for what the bend leaves.

Spaces: world; lengths in scene units.
"""

from __future__ import annotations

from collections.abc import Sequence

import bpy

import numpy as np

from ...kernel import Lattice
from ...kernel.errors import InputError
from ...kernel.paths import (
    BentLattice,
    PathMap,
    Travel,
    bend_lattice,
    points_along,
    travel_lattice,
)
from ..capture.samples import SampleSet, stored_samples
from ..feet.plants import plant_setup_of
from .lattice_object import warp_options, write_points
from .pins import Pin, PinReport, clear_point_keys, solve_lattice, store_pins, stored_pins


def path_step(frame_count: int, resolution: Sequence[int]) -> int:
    """Frames between path pins: a pin for every other point of the lattice
    along its longest axis (the travel's). The lattice is already fitted to the
    path: its pins are corrections, and as many pins as it has points along the
    travel would leave no freedom for other pins (nor for any detail but by
    shearing across it)."""
    pins = max(resolution) // 2 + 1
    return max(int(np.ceil((frame_count - 1) / max(pins - 1, 1))), 1)


def _user_positions(lattice_object: bpy.types.Object, samples: SampleSet) -> np.ndarray:
    """(N, 3) world positions of the controls the user warps (the legs captured
    only for planting left out), every frame: what the lattice encloses."""
    added = set(plant_setup_of(lattice_object).added)
    chosen = [c for c, ref in enumerate(samples.controls) if ref.label not in added]
    return samples.world_matrices()[:, chosen or slice(None), :3, 3].reshape(-1, 3)


def relay_lattice(lattice_object: bpy.types.Object, lattice: Lattice) -> None:
    """Give the Blender lattice object ``lattice``'s box, resolution and points
    (its earlier shape and point keys replaced); interpolation kept."""
    data = lattice_object.data
    clear_point_keys(data)
    data.points_u, data.points_v, data.points_w = lattice.resolution
    local = np.eye(4)
    local[:3, :3] = np.diag(lattice.box_extent_local)
    local[:3, 3] = lattice.grid_start + lattice.box_extent_local / 2.0
    # The resized data's rest grid spans -0.5..0.5 (as create_lattice_object's).
    lattice_object.matrix_world = (lattice.matrix_world @ local).T.tolist()
    lattice_object.spacewarp.resolution = lattice.resolution
    write_points(lattice_object, lattice)


def _path_lattice(
    lattice_object: bpy.types.Object, samples: SampleSet, path_map: PathMap
) -> BentLattice:
    """The lattice laid along the path: oriented along the travel, as many
    points along it as the path's turning needs, every point placed by the
    path's map (``kernel.paths.bend_lattice``)."""
    data = lattice_object.data
    settings = lattice_object.spacewarp
    counts = (data.points_u, data.points_v, data.points_w)
    across = min(counts)
    enclosed = _user_positions(lattice_object, samples)
    options = {**warp_options(settings), "padding": settings.padding}
    box = travel_lattice(path_map.travel, enclosed, (across, 2, across), **options)
    along = points_along(path_map, float(box.box_size[0]), least=max(counts))
    rest = travel_lattice(path_map.travel, enclosed, (across, along, across), **options)
    return bend_lattice(rest, path_map)


def follow_path(
    context: bpy.types.Context,
    lattice_object: bpy.types.Object,
    path: np.ndarray,
    control: str = "",
    step: int | None = None,
    tolerance: float | None = None,
) -> PinReport:
    """Lay the motion along ``path`` (N, 3) as Blender's Curve modifier bends a
    mesh: the lattice is re-laid along the travel of ``control`` (default the
    lattice's first) and bent along the path (``kernel.paths``), then the
    control is pinned on the path every ``step`` frames (default
    ``path_step``; replacing earlier path pins) and those pins, with the
    others, solved as small corrections (``tolerance`` as ``solve_lattice``'s);
    the PinReport (``narrowing`` below 1 where the path turns tighter than the
    lattice is wide)."""
    samples = stored_samples(lattice_object)
    labels = [ref.label for ref in samples.controls]
    control = control or lattice_object.spacewarp.controls[0].label
    if control not in labels:
        raise InputError(f"{control}: not a control of '{lattice_object.name}'")
    source = samples.world_matrices()[:, labels.index(control), :3, 3]
    path_map = PathMap.of(Travel.of(source), path)
    bent = _path_lattice(lattice_object, samples, path_map)
    # Positions only: the bent lattice turns the control with the path.
    targets = bent.path_map.apply(source)
    count = len(samples.frames)
    if step is None or step <= 0:
        step = path_step(count, bent.lattice.resolution)
    indices = sorted({*range(0, count, int(step)), count - 1})
    settings = lattice_object.spacewarp
    kept = [p for p in stored_pins(settings) if not p.path]
    made = [
        Pin(control, int(samples.frames[i]), tuple(float(v) for v in targets[i]), path=True)
        for i in indices
    ]
    relay_lattice(lattice_object, bent.lattice)
    store_pins(settings, kept + made)
    report = solve_lattice(context, lattice_object, tolerance=tolerance)
    report.narrowing = bent.path_map.narrowing
    # Past the path's end the lattice only runs straight on: a miss of the path.
    past = path_map.travel.coordinates(source)[:, 0] - path_map.length
    report.path_length = path_map.length
    report.past_end = max(float(past.max()), 0.0)
    report.past_end_frames = [int(f) for f in samples.frames[past > report.tolerance]]
    return report


def curve_points(curve_object: bpy.types.Object) -> np.ndarray:
    """World points (N, 3) along the centre line of a curve object's first
    spline, as Blender evaluates it (at its own resolution): a bevelled or
    extruded curve's tube is left out (a copy without them is evaluated)."""
    if curve_object is None or curve_object.type != "CURVE":
        what = "nothing" if curve_object is None else f"'{curve_object.name}'"
        raise InputError(f"follow: expected a curve object, not {what}")
    if not len(curve_object.data.splines):  # Blender evaluates it to no mesh at all
        raise InputError(f"'{curve_object.name}' has no splines: the path has no length")
    centre = curve_object.data.copy()
    centre.bevel_depth, centre.extrude, centre.bevel_mode = 0.0, 0.0, "ROUND"
    centre.bevel_object = centre.taper_object = None
    if centre.dimensions == "2D":
        centre.fill_mode = "NONE"
    line = bpy.data.objects.new(f".{curve_object.name}.centre", centre)
    line.matrix_world = curve_object.matrix_world
    bpy.context.scene.collection.objects.link(line)
    try:
        local = _evaluated_line(line, curve_object.name)
    finally:
        bpy.data.objects.remove(line)
        bpy.data.curves.remove(centre)
    matrix = np.array(curve_object.matrix_world, dtype=float)
    return local @ matrix[:3, :3].T + matrix[:3, 3]


def _evaluated_line(curve_object: bpy.types.Object, name: str) -> np.ndarray:
    """Local points (N, 3) of the evaluated mesh of an unbevelled curve object,
    in order along its first spline."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    evaluated = curve_object.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        count = len(mesh.vertices)
        if count < 2:
            raise InputError(f"'{name}' has fewer than two points")
        flat = np.empty(count * 3)
        mesh.vertices.foreach_get("co", flat)
        local = flat.reshape(-1, 3)
        edges = np.empty(len(mesh.edges) * 2, dtype=int)
        mesh.edges.foreach_get("vertices", edges)
    finally:
        evaluated.to_mesh_clear()
    return local[_chain(edges.reshape(-1, 2), count)]


def _chain(edges: np.ndarray, count: int) -> np.ndarray:
    """Vertex order along a polyline given by its edges (the first spline): from
    an end (any vertex of a closed one), each step to a neighbour not yet visited."""
    if not len(edges):
        return np.arange(count)
    neighbours: dict[int, list[int]] = {}
    for a, b in edges:
        neighbours.setdefault(int(a), []).append(int(b))
        neighbours.setdefault(int(b), []).append(int(a))
    start = next((v for v, n in neighbours.items() if len(n) == 1), int(edges[0, 0]))
    order, visited = [start], {start}
    while nxt := [v for v in neighbours[order[-1]] if v not in visited]:
        order.append(nxt[0])
        visited.add(nxt[0])
    return np.array(order)
