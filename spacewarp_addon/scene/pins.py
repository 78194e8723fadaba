"""Pins: "at frame f this control goes there", stored on a Spacewarp lattice,
and the lattice solved to meet them (``kernel.pins``); a path to follow turned
into pins along it.

A pin's source point is the control's captured world position at its frame.
One still lattice meets every pin it can; pins it cannot meet together (one
point of space asked to go two places at two frames) are met by keying the
lattice at each pinned frame (each frame's own smallest change), unless the
lattice must stay still, where they are met in the least-squares sense and
each pin's residual is reported.

Spaces: world. Targets (3,) in scene units; orientations as quaternions (w, x, y, z).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import bpy

import numpy as np

from ..kernel.pins import BENDING, Pins, PinSolution, solve_pins
from ..kernel.rotation import matrix_to_quaternion, quaternion_to_matrix
from .capture import SampleSet
from .compat import channelbag_for_slot
from .controls import ControlRef
from .lattice_object import SAMPLES_KEY, kernel_lattice, warp_options, write_points

#: A pin is met when its control ends within this distance of its target (scene units).
PIN_TOLERANCE = 1e-4


class PinError(ValueError):
    """Pins that cannot be solved, with the reason for the user."""


@dataclass(frozen=True)
class Pin:
    """Control ``control`` (a label) at scene frame ``frame`` goes to world
    ``target`` (3,), its axes to ``rotation`` (4,) when given, with ``weight``."""

    control: str
    frame: int
    target: tuple[float, float, float]
    rotation: tuple[float, float, float, float] | None = None
    weight: float = 1.0
    path: bool = False  # made by Follow Path (replaced by the next one)


def stored_pins(settings) -> list[Pin]:
    return [
        Pin(
            p.control,
            p.frame,
            tuple(p.target),
            tuple(p.rotation) if p.use_rotation else None,
            p.weight,
            p.from_path,
        )
        for p in settings.pins
    ]


#: True while pins are being written: their fields' update callbacks must not
#: solve half-written pins.
_storing = False


def store_pins(settings, pins: list[Pin]) -> None:
    """Replace the pins on a lattice's settings (saved with the file)."""
    global _storing
    _storing = True
    try:
        _write_pins(settings, pins)
    finally:
        _storing = False


def _write_pins(settings, pins: list[Pin]) -> None:
    settings.pins.clear()
    for pin in pins:
        item = settings.pins.add()
        item.control, item.frame, item.target = pin.control, pin.frame, pin.target
        item.use_rotation = pin.rotation is not None
        if pin.rotation is not None:
            item.rotation = pin.rotation
        item.weight, item.from_path = pin.weight, pin.path
    settings.active_pin = max(len(settings.pins) - 1, 0)


def remove_pin(settings, index: int) -> bool:
    """Remove pin ``index``; False when there is none there."""
    if not 0 <= index < len(settings.pins):
        return False
    settings.pins.remove(index)
    settings.active_pin = max(min(index, len(settings.pins) - 1), 0)
    return True


def _samples(lattice_object) -> SampleSet:
    if SAMPLES_KEY not in lattice_object:
        raise PinError(f"'{lattice_object.name}' has no captured motion: build the lattice again")
    return SampleSet.from_idprop(lattice_object[SAMPLES_KEY])


def _source(samples: SampleSet, pin: Pin, world: np.ndarray) -> np.ndarray:
    """The pinned control's captured world matrix (4, 4) at the pin's frame."""
    labels = [ref.label for ref in samples.controls]
    if pin.control not in labels:
        raise PinError(f"pin {pin.control}@{pin.frame}: not a control of this lattice")
    frames = samples.frames
    if not frames[0] - 1e-6 <= pin.frame <= frames[-1] + 1e-6:
        raise PinError(
            f"pin {pin.control}@{pin.frame}: outside the lattice's frames "
            f"{int(frames[0])} to {int(frames[-1])}"
        )
    if not (np.isfinite(pin.target).all() and np.isfinite(pin.weight) and pin.weight > 0):
        raise PinError(f"pin {pin.control}@{pin.frame}: its target and weight must be finite")
    index = int(np.argmin(np.abs(frames - pin.frame)))
    return world[index, labels.index(pin.control)]


def kernel_pins(samples: SampleSet, pins: list[Pin]) -> Pins:
    """The kernel's pins (source points and targets) of stored pins."""
    world = samples.world_matrices()
    sources = np.array([_source(samples, pin, world) for pin in pins]).reshape(-1, 4, 4)
    rotations = sources[:, :3, :3] / np.linalg.norm(sources[:, :3, :3], axis=1)[:, None, :]
    oriented = np.array([pin.rotation is not None for pin in pins], dtype=bool)
    targets = np.array(
        [quaternion_to_matrix(np.array([p.rotation]))[0] if p.rotation else np.eye(3) for p in pins]
    ).reshape(-1, 3, 3)
    return Pins(
        sources[:, :3, 3].copy(),
        np.array([pin.target for pin in pins], dtype=float).reshape(-1, 3),
        np.array([pin.weight for pin in pins], dtype=float),
        rotations if oriented.any() else None,
        targets if oriented.any() else None,
        oriented if oriented.any() else None,
    )


@dataclass
class PinReport:
    """How the pins were met: each pin's residual (scene units) and turn
    (degrees), the frames the lattice was keyed at (none: still), the share of
    the change applied where a full one folded a cell."""

    pins: list[Pin]
    residuals: list[float]
    turns: list[float]
    keyed_frames: list[int] = field(default_factory=list)
    damping: float = 1.0
    folded: bool = False

    @property
    def met(self) -> bool:
        return all(r <= PIN_TOLERANCE for r in self.residuals)

    def as_dict(self) -> dict:
        return {
            "pins": [
                {
                    "control": p.control,
                    "frame": p.frame,
                    "target": list(p.target),
                    "residual": r,
                    "turn_residual": t,
                }
                for p, r, t in zip(self.pins, self.residuals, self.turns, strict=True)
            ],
            "keyed_frames": self.keyed_frames,
            "damping": self.damping,
            "folded": self.folded,
        }

    def summary(self) -> str:
        worst = max(self.residuals, default=0.0)
        how = f"keyed at {len(self.keyed_frames)} frames" if self.keyed_frames else "still"
        text = f"{len(self.pins)} pins, lattice {how}, largest miss {worst:.3g} units"
        if self.damping < 1.0:
            text += (
                f"; scaled to {self.damping:.0%} so that no cell folds (a lattice with "
                "more points along the motion bends further)"
            )
        if not self.met:
            text += "; not every pin can be met"
        return text


def _point_paths(data) -> list[str]:
    return [f"points[{i}].co_deform" for i in range(len(data.points))]


def clear_point_keys(data) -> None:
    """Remove the keys of the lattice data's point positions (an earlier solve's)."""
    adt = data.animation_data
    if adt is None or adt.action is None:
        return
    bag = channelbag_for_slot(adt.action, adt.action_slot)
    if bag is None:
        return
    paths = set(_point_paths(data))
    for fcurve in [fc for fc in bag.fcurves if fc.data_path in paths]:
        bag.fcurves.remove(fcurve)


def _key_points(ob, lattices, frames) -> None:
    data = ob.data
    paths = _point_paths(data)
    for lattice, frame in zip(lattices, frames, strict=True):
        write_points(ob, lattice)
        for path in paths:
            data.keyframe_insert(path, frame=frame)


def solve_lattice(context, lattice_object, still: bool | None = None) -> PinReport:
    """Solve the lattice to meet its pins (PinError, nothing changed, when they
    cannot be solved). ``still`` None takes the lattice's setting."""
    settings = lattice_object.spacewarp
    pins = stored_pins(settings)
    if not pins:
        raise PinError(f"'{lattice_object.name}' has no pins: add one first")
    samples = _samples(lattice_object)
    kernel = kernel_pins(samples, pins)
    still = settings.still_lattice if still is None else still
    base = kernel_lattice(lattice_object, **warp_options(settings))
    # A path reshapes the whole lattice: bending energy (cross-sections turn).
    metric = BENDING if any(pin.path for pin in pins) else {}
    together = solve_pins(base, kernel, **metric)
    frames = sorted({pin.frame for pin in pins})
    # Keyed only for pins that conflict: where folds held the still solve back,
    # each frame alone would be held back as much.
    conflict = together.residuals.max() > PIN_TOLERANCE and together.damping >= 1.0
    if still or len(frames) == 1 or not conflict:
        clear_point_keys(lattice_object.data)
        write_points(lattice_object, together.lattice)
        return _report(pins, [together], [])
    # One offset set per pinned frame, keyed: each frame's own smallest change.
    solutions = []
    for frame in frames:
        chosen = [i for i, pin in enumerate(pins) if pin.frame == frame]
        solutions.append(solve_pins(base, _subset(kernel, chosen), **metric))
    clear_point_keys(lattice_object.data)
    _key_points(lattice_object, [s.lattice for s in solutions], frames)
    context.scene.frame_set(context.scene.frame_current)
    return _report(pins, solutions, frames)


def solve_live(context, lattice_object) -> PinReport | None:
    """Solve the pins of a lattice whose live preview is on (the preview then
    shows the result); None when it is off or the pins cannot be solved now
    (the panel's Solve Pins says why)."""
    settings = getattr(lattice_object, "spacewarp", None)
    if _storing or settings is None or not settings.preview or not len(settings.pins):
        return None
    try:
        return solve_lattice(context, lattice_object)
    except (PinError, ValueError):
        return None


def _subset(pins: Pins, chosen) -> Pins:
    def take(a):
        return None if a is None else a[chosen]

    return Pins(
        pins.points[chosen],
        pins.targets[chosen],
        pins.weights[chosen],
        take(pins.rotations),
        take(pins.target_rotations),
        take(pins.oriented),
    )


def _report(pins: list[Pin], solutions: list[PinSolution], frames: list[int]) -> PinReport:
    if not frames:
        (solution,) = solutions
        residuals, turns = solution.residuals.tolist(), solution.turn_residuals.tolist()
    else:
        residuals, turns = [0.0] * len(pins), [0.0] * len(pins)
        for frame, solution in zip(frames, solutions, strict=True):
            chosen = [i for i, pin in enumerate(pins) if pin.frame == frame]
            for j, i in enumerate(chosen):
                residuals[i] = float(solution.residuals[j])
                turns[i] = float(solution.turn_residuals[j])
    return PinReport(
        pins,
        residuals,
        turns,
        list(frames),
        min(s.damping for s in solutions),
        any(s.folded for s in solutions),
    )


def current_world(context, ref: ControlRef) -> np.ndarray:
    """(4, 4) the control's world matrix as Blender evaluates it now."""
    ob = ref.object().evaluated_get(context.evaluated_depsgraph_get())
    world = np.array(ob.matrix_world, dtype=float)
    if ref.is_bone:
        world = world @ np.array(ob.pose.bones[ref.bone_name].matrix, dtype=float)
    return world


def pin_where_it_is(context, lattice_object, ref: ControlRef) -> Pin:
    """Pin a control at the current frame where it is now, replacing a pin of
    it at that frame (a control dragged in the viewport while the preview is on)."""
    world = current_world(context, ref)
    pin = Pin(ref.label, int(context.scene.frame_current), tuple(float(v) for v in world[:3, 3]))
    samples = _samples(lattice_object)
    _source(samples, pin, samples.world_matrices())  # checks it
    settings = lattice_object.spacewarp
    kept = [p for p in stored_pins(settings) if (p.control, p.frame) != (pin.control, pin.frame)]
    store_pins(settings, [*kept, pin])
    return pin


def add_pin(
    context, lattice_object, control: str, to_cursor=False, with_rotation=False, weight=1.0
) -> Pin:
    """Pin ``control`` (a label) at the current frame where it is now (after the
    animator moved it) or at the 3D cursor; with its orientation if asked."""
    samples = _samples(lattice_object)
    if control not in [ref.label for ref in samples.controls]:
        raise PinError(f"{control}: not a control of '{lattice_object.name}'")
    world = current_world(context, ControlRef.parse(control))
    target = np.array(context.scene.cursor.location) if to_cursor else world[:3, 3]
    rotation = None
    if with_rotation:
        axes = world[:3, :3] / np.linalg.norm(world[:3, :3], axis=0)
        rotation = tuple(float(v) for v in matrix_to_quaternion(axes[None])[0])
    pin = Pin(
        control,
        int(context.scene.frame_current),
        tuple(float(v) for v in target),
        rotation,
        weight,
    )
    _source(samples, pin, samples.world_matrices())  # checks it
    store_pins(lattice_object.spacewarp, [*stored_pins(lattice_object.spacewarp), pin])
    return pin


def _along(path: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Points (F, 3) at arc lengths ``distance`` (F,) along a polyline (N, 3);
    before its start and past its end, straight on along its end segments."""
    segments = np.linalg.norm(np.diff(path, axis=0), axis=1)
    along = np.concatenate([[0.0], np.cumsum(segments)])
    if along[-1] <= 0:
        raise PinError("the path has no length")
    first = (path[1] - path[0]) / max(segments[0], 1e-12)
    last = (path[-1] - path[-2]) / max(segments[-1], 1e-12)
    out = np.empty((len(distance), 3))
    for axis in range(3):
        out[:, axis] = np.interp(distance, along, path[:, axis])
    before, beyond = distance < 0, distance > along[-1]
    out[before] = path[0] + distance[before, None] * first
    out[beyond] = path[-1] + (distance[beyond, None] - along[-1]) * last
    return out


def _heading(vectors: np.ndarray) -> np.ndarray:
    return np.arctan2(vectors[..., 1], vectors[..., 0])


def path_targets(source: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Targets (F, 3) that carry a control's source positions (F, 3) along a path
    (N, 3), and (F,) the turn (radians about world Z) from its heading to the
    path's there.

    As Blender's Curve modifier bends a mesh: the source's straight line of
    travel (from its first ground position towards its last) is laid along the
    path by arc length from the path's start, and what lies beside the line
    (a walk's side to side) stays as far beside the path; heights follow the
    path's rise from its start. A straight path along the line of travel
    changes nothing."""
    path = np.asarray(path, dtype=float)
    start = source[0, :2]
    travel = source[-1, :2] - start
    if np.linalg.norm(travel) <= 1e-12:
        raise PinError("the control does not travel: nothing to carry along a path")
    forward = travel / np.linalg.norm(travel)
    side = np.array([-forward[1], forward[0]])
    along = (source[:, :2] - start) @ forward
    beside = (source[:, :2] - start) @ side
    on_path = _along(path, along)
    total = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    step = max(total * 1e-3, 1e-9)
    tangent = _along(path, along + step) - _along(path, along - step)
    tangent = tangent[:, :2] / np.linalg.norm(tangent[:, :2], axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    out = np.empty_like(source)
    out[:, :2] = on_path[:, :2] + beside[:, None] * normal
    out[:, 2] = source[:, 2] + (on_path[:, 2] - path[0, 2])
    turn = np.unwrap(_heading(tangent) - _heading(forward))
    return out, turn


def path_step(frame_count: int, resolution) -> int:
    """Frames between path pins: two pins per lattice cell along the lattice's
    longest axis (denser pins ask for detail the lattice cannot bend)."""
    pins = 2 * (max(resolution) - 1) + 1
    return max(int(np.ceil((frame_count - 1) / max(pins - 1, 1))), 1)


def follow_path(context, lattice_object, path: np.ndarray, control: str = "", step=None):
    """Pin a control (default the lattice's first) along ``path`` (N, 3) every
    ``step`` frames (default ``path_step``; replacing earlier path pins) and
    solve; the PinReport."""
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) < 2 or not np.isfinite(path).all():
        raise PinError("a path needs two or more finite world points (x, y, z)")
    samples = _samples(lattice_object)
    labels = [ref.label for ref in samples.controls]
    control = control or lattice_object.spacewarp.controls[0].label
    if control not in labels:
        raise PinError(f"{control}: not a control of '{lattice_object.name}'")
    world = samples.world_matrices()[:, labels.index(control)]
    # Positions only: the path's map of space is locally a turn, and the
    # lattice bent through them turns the control with it.
    targets, _ = path_targets(world[:, :3, 3], path)
    count = len(samples.frames)
    data = lattice_object.data
    if step is None or step <= 0:
        step = path_step(count, (data.points_u, data.points_v, data.points_w))
    indices = sorted({*range(0, count, int(step)), count - 1})
    kept = [p for p in stored_pins(lattice_object.spacewarp) if not p.path]
    made = [
        Pin(control, int(samples.frames[i]), tuple(float(v) for v in targets[i]), path=True)
        for i in indices
    ]
    settings = lattice_object.spacewarp
    before = stored_pins(settings)
    store_pins(settings, kept + made)
    try:
        return solve_lattice(context, lattice_object)
    except PinError:
        store_pins(settings, before)
        raise


def curve_points(curve_object) -> np.ndarray:
    """World points (N, 3) along a curve object's first spline, as Blender
    evaluates it (at its own resolution)."""
    if curve_object is None or curve_object.type != "CURVE":
        raise PinError("follow: expected a curve object")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = curve_object.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        count = len(mesh.vertices)
        if count < 2:
            raise PinError(f"'{curve_object.name}' has fewer than two points")
        flat = np.empty(count * 3)
        mesh.vertices.foreach_get("co", flat)
        local = flat.reshape(-1, 3)
        edges = np.empty(len(mesh.edges) * 2, dtype=int)
        mesh.edges.foreach_get("vertices", edges)
    finally:
        evaluated.to_mesh_clear()
    order = _chain(edges.reshape(-1, 2), count)
    matrix = np.array(curve_object.matrix_world, dtype=float)
    return local[order] @ matrix[:3, :3].T + matrix[:3, 3]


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


def points_file(path: str) -> np.ndarray:
    """World points (N, 3) from a JSON list of [x, y, z]."""
    try:
        with open(path, encoding="utf-8") as handle:
            points = np.array(json.load(handle), dtype=float)
    except (OSError, UnicodeDecodeError, ValueError, TypeError, RecursionError) as error:
        raise PinError(f"cannot read the points file: {error}") from None
    if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
        raise PinError("the points file must be a list of finite [x, y, z]")
    return points
