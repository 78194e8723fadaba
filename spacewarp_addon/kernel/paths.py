"""Laying a motion along a path, as Blender's Curve modifier bends a mesh: the
motion's straight line of travel goes along the path by arc length, and what
lies beside it or above it stays as far beside and above the path, turned with
the path's rotation-minimizing frame (Wang et al. 2008, double reflection).

The lattice carries the bend: oriented along the travel, with as many points
along it as the path's turning needs, its slices placed on the path at their
arc length and turned with the frame there (the control points fitted by
least squares so that the warp itself, not only its control points, follows
the map: a Bernstein lattice of many points is far from its control points). Where the path turns
tighter than the lattice is wide, the inner side would fold: the lattice is
narrowed across the travel until no cell folds.

Shapes: a path is (N, 3) world points; frames are (N, 3) unit tangents,
normals (the path's "side") and binormals (its "up").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .basis import axis_basis
from .errors import InputError
from .lattice import Lattice
from .stretch import cell_folds

#: Blender's limit of points along one lattice axis.
MAX_POINTS = 64
#: Degrees of the path's turning one lattice cell along the travel carries.
DEGREES_PER_CELL = 7.5
#: Cells along the travel for every lattice width of path length (a long
#: straight path still bends smoothly where it turns).
CELLS_PER_WIDTH = 1.0
#: The lattice's half width across the travel times the path's curvature is
#: kept below this (1 folds the inner side; the lattice's smoothing folds sooner).
NARROW_LIMIT = 0.85
#: Samples per cell edge of the fit of the lattice to the path's map.
FIT_SAMPLES = 3
#: Weight of the fit's second differences, relative to its data (keeps a
#: high-degree axis from oscillating between its samples).
FIT_SMOOTHING = 1e-4
#: Narrowing steps tried when the placed lattice still folds a cell.
NARROW_STEPS = 8


def arc_lengths(path: np.ndarray) -> np.ndarray:
    """(N,) distance along the polyline ``path`` (N, 3) from its start."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def clean_path(path: np.ndarray) -> np.ndarray:
    """The path (N, 3) without repeated points; InputError when it has no length."""
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) < 2 or not np.isfinite(path).all():
        raise InputError("a path needs two or more finite world points (x, y, z)")
    scale = max(float(np.abs(path).max()), 1.0)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9 * scale])
    path = path[keep]
    if len(path) < 2:
        raise InputError("the path has no length")
    return path


def vertex_tangents(path: np.ndarray) -> np.ndarray:
    """(N, 3) unit tangents at the path's points (mean of the adjoining segments)."""
    segments = np.diff(path, axis=0)
    segments /= np.linalg.norm(segments, axis=1, keepdims=True)
    tangents = np.empty_like(path)
    tangents[0], tangents[-1] = segments[0], segments[-1]
    middle = segments[:-1] + segments[1:]
    norms = np.linalg.norm(middle, axis=1, keepdims=True)
    # A hairpin (segments opposite): the incoming direction.
    tangents[1:-1] = np.where(norms > 1e-9, middle / np.maximum(norms, 1e-300), segments[:-1])
    return tangents


def total_turning(path: np.ndarray) -> float:
    """Radians the path's direction turns in all, along its segments."""
    segments = np.diff(path, axis=0)
    segments /= np.linalg.norm(segments, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", segments[:-1], segments[1:])
    return float(np.arccos(np.clip(cos, -1.0, 1.0)).sum())


def rotation_minimizing_normals(
    path: np.ndarray, tangents: np.ndarray, first: np.ndarray
) -> np.ndarray:
    """(N, 3) normals along the path, ``first`` (3,) at its start (perpendicular
    to the first tangent), carried by double reflection: the frame turns only as
    much as the tangent does (no twist about it)."""
    normals = np.empty_like(path)
    normals[0] = first
    # A sequence over the path's own points (tens to hundreds), each step
    # depending on the last: no per-sample work of the motion or lattice.
    for i in range(len(path) - 1):
        v1 = path[i + 1] - path[i]
        c1 = v1 @ v1
        r = normals[i] - (2.0 / c1) * (v1 @ normals[i]) * v1
        t = tangents[i] - (2.0 / c1) * (v1 @ tangents[i]) * v1
        v2 = tangents[i + 1] - t
        c2 = v2 @ v2
        normals[i + 1] = r - (2.0 / c2) * (v2 @ r) * v2 if c2 > 1e-300 else r
        normals[i + 1] -= (normals[i + 1] @ tangents[i + 1]) * tangents[i + 1]
        normals[i + 1] /= np.linalg.norm(normals[i + 1])
    return normals


@dataclass(frozen=True)
class Travel:
    """A motion's straight line of travel: it starts at ``origin`` (3,), goes
    along ``forward`` (3,, horizontal), with ``side`` (left of it) and ``up``
    (world Z); ``length`` how far it goes (scene units)."""

    origin: np.ndarray
    forward: np.ndarray
    side: np.ndarray
    up: np.ndarray
    length: float

    @classmethod
    def of(cls, positions: np.ndarray) -> Travel:
        """The travel of a control's positions (F, 3): from its first ground
        position towards its last."""
        positions = np.asarray(positions, dtype=float)
        travel = positions[-1, :2] - positions[0, :2]
        length = float(np.linalg.norm(travel))
        if length <= 1e-9 * max(float(np.abs(positions).max()), 1.0):
            raise InputError("the control does not travel: nothing to carry along a path")
        forward = np.array([*(travel / length), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        return cls(positions[0].copy(), forward, np.cross(up, forward), up, length)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) columns (right, forward, up): a lattice box along the travel."""
        return np.stack([np.cross(self.forward, self.up), self.forward, self.up], axis=1)

    def coordinates(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) of world points (..., 3): (along, beside, above) the travel."""
        offset = np.asarray(points, dtype=float) - self.origin
        return np.stack([offset @ self.forward, offset @ self.side, offset @ self.up], axis=-1)


@dataclass(frozen=True)
class PathMap:
    """The bend of space that lays a travel along a path.

    Attributes:
        travel: the motion's line of travel.
        path: (N, 3) world points; the travel's origin goes to the first
            (at the origin's own height above it, for a path on the ground).
        along: (N,) arc lengths.
        tangents, normals, binormals: (N, 3) its rotation-minimizing frame,
            normals where the travel's ``side`` goes, binormals its ``up``.
        narrowing: share (0..1] of the distances beside the travel kept.
    """

    travel: Travel
    path: np.ndarray
    along: np.ndarray
    tangents: np.ndarray
    normals: np.ndarray
    binormals: np.ndarray
    narrowing: float = 1.0

    @classmethod
    def of(cls, travel: Travel, path: np.ndarray) -> PathMap:
        path = clean_path(path)
        tangents = vertex_tangents(path)
        up = travel.up - (travel.up @ tangents[0]) * tangents[0]
        if np.linalg.norm(up) < 1e-6:  # starts straight up: any side will do
            up = travel.forward - (travel.forward @ tangents[0]) * tangents[0]
        up /= np.linalg.norm(up)
        first = np.cross(up, tangents[0])
        normals = rotation_minimizing_normals(path, tangents, first)
        binormals = np.cross(tangents, normals)
        return cls(travel, path, arc_lengths(path), tangents, normals, binormals)

    @property
    def length(self) -> float:
        return float(self.along[-1])

    def frames_at(
        self, distance: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Points, tangents, normals and binormals (M, 3) at arc lengths (M,);
        before the start and past the end, straight on along the end frames."""
        distance = np.asarray(distance, dtype=float).reshape(-1)
        inside = np.clip(distance, 0.0, self.length)
        index = np.clip(
            np.searchsorted(self.along, inside, side="right") - 1, 0, len(self.along) - 2
        )
        span = self.along[index + 1] - self.along[index]
        t = ((inside - self.along[index]) / span)[:, None]
        point = (1 - t) * self.path[index] + t * self.path[index + 1]
        # Beyond the ends: straight on along the end tangents.
        point += (distance - inside)[:, None] * self.tangents[np.where(distance < 0, 0, -1)]

        def blend(frame: np.ndarray | float):
            value = (1 - t) * frame[index] + t * frame[index + 1]
            return value / np.linalg.norm(value, axis=1, keepdims=True)

        tangent = blend(self.tangents)
        normal = blend(self.normals)
        normal -= np.einsum("ij,ij->i", normal, tangent)[:, None] * tangent
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        return point, tangent, normal, np.cross(tangent, normal)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) bent along the path (same shape)."""
        points = np.asarray(points, dtype=float)
        local = self.travel.coordinates(points).reshape(-1, 3)
        # Heights kept: the origin goes to the path's start at its own height above it.
        height = self.travel.origin @ self.travel.up - self.path[0] @ self.travel.up
        point, _, normal, binormal = self.frames_at(local[:, 0])
        beside = local[:, 1:2] * self.narrowing
        above = local[:, 2:3] + height
        out = point + beside * normal + above * binormal
        return out.reshape(points.shape)

    def heading_turn(self, distance: np.ndarray | float) -> np.ndarray:
        """(M,) radians about ``up`` from the travel's heading to the path's at
        arc lengths (M,), unwrapped."""
        _, tangent, _, _ = self.frames_at(distance)
        cross = np.cross(self.travel.forward, tangent) @ self.travel.up
        return np.unwrap(np.arctan2(cross, tangent @ self.travel.forward))


def points_along(path_map: PathMap, width: float, least: int = 4) -> int:
    """Lattice points along the travel the path needs (``least`` to ``MAX_POINTS``):
    a cell per ``DEGREES_PER_CELL`` of its turning, and at least
    ``CELLS_PER_WIDTH`` cells per ``width`` (the lattice's, across the travel)
    of its length."""
    turning = np.degrees(total_turning(path_map.path))
    cells = max(turning / DEGREES_PER_CELL, CELLS_PER_WIDTH * path_map.length / max(width, 1e-9))
    return int(np.clip(int(np.ceil(cells)) + 1, least, MAX_POINTS))


def travel_lattice(
    travel: Travel, points: np.ndarray, resolution: Sequence[int], padding: float = 0.1, **options
) -> Lattice:
    """The undeformed lattice (``Lattice.enclosing``) of world ``points`` (N, 3)
    oriented along the travel: axes (right, forward, up); ``resolution`` (3,)
    with its second count along the travel."""
    return Lattice.enclosing(
        points, orientation=travel.rotation, padding=padding, resolution=resolution, **options
    )


def tightest_curvature(path_map: PathMap, lattice: Lattice) -> float:
    """Largest curvature (1 / scene units) of the path over the lattice's cells
    along the travel: the tangent's turn between neighbouring slices over their
    distance (finer turns than a cell the lattice cannot follow anyway)."""
    slices = path_map.travel.coordinates(lattice.rest_points[0, :, 0])[:, 0]
    _, tangent, _, _ = path_map.frames_at(slices)
    cos = np.clip(np.einsum("ij,ij->i", tangent[:-1], tangent[1:]), -1.0, 1.0)
    return float((np.arccos(cos) / np.maximum(np.diff(slices), 1e-12)).max(initial=0.0))


@dataclass(frozen=True)
class BentLattice:
    """A lattice laid along a path: ``lattice`` with its points placed, the
    ``path_map`` used (its ``narrowing`` the share of the width kept), and
    whether a cell still ``folded`` (only if narrowing could not help)."""

    lattice: Lattice
    path_map: PathMap
    folded: bool

    @property
    def narrowed(self) -> bool:
        return self.path_map.narrowing < 1.0


def _axis_fit(count: int, interpolation: str, samples: np.ndarray) -> np.ndarray:
    """(count, S) the least-squares fit of one axis: values at ``samples`` (S,)
    (index units) to control values, smoothed a little (second differences) so
    that a high degree does not oscillate."""
    basis = axis_basis(samples, count, interpolation, "CLAMP", 1.0, False)[0]  # (count, S)
    normal = basis @ basis.T
    second = np.diff(np.eye(count), 2, axis=0)
    normal += FIT_SMOOTHING * np.trace(normal) / count * (second.T @ second)
    return np.linalg.solve(normal, basis)


def fit_points(lattice: Lattice, mapping: np.ndarray) -> np.ndarray:
    """(l, m, n, 3) control points whose FFD best matches ``mapping`` (world
    points (..., 3) to world points) over the whole box: the displacement is
    sampled on a grid a few times finer than the lattice's and fitted axis by
    axis (the FFD is a tensor product), so that the warp, not only its
    control points, follows the map."""
    counts = lattice.resolution
    samples = [np.linspace(0.0, c - 1.0, FIT_SAMPLES * (c - 1) + 1) for c in counts]
    grid = np.stack(np.meshgrid(*samples, indexing="ij"), axis=-1)
    local = lattice.grid_start + grid * lattice.grid_step
    world = local @ lattice.matrix_world[:3, :3].T + lattice.matrix_world[:3, 3]
    values = mapping(world) - world  # (Su, Sv, Sw, 3)
    for axis, (count, kind, at) in enumerate(
        zip(counts, lattice.interpolation, samples, strict=True)
    ):
        fit = _axis_fit(count, kind, at)  # (count, S)
        values = np.moveaxis(np.tensordot(fit, values, axes=([1], [axis])), 0, axis)
    return lattice.rest_points + values


def bend_lattice(lattice: Lattice, path_map: PathMap) -> BentLattice:
    """``lattice`` (undeformed, along the travel) with every point placed by
    ``path_map``: slices across the travel go onto the path at their arc
    length, turned with its frame. Narrowed across the travel where the path
    turns tighter than the lattice is wide, until no cell folds."""
    beside = np.abs(path_map.travel.coordinates(lattice.rest_points)[..., 1]).max()
    bend = tightest_curvature(path_map, lattice) * beside
    narrowing = min(1.0, NARROW_LIMIT / bend) if bend > 0 else 1.0
    for _ in range(NARROW_STEPS):
        shaped = replace(path_map, narrowing=narrowing)
        placed = lattice.with_points(fit_points(lattice, shaped.apply))
        folded = bool(cell_folds(placed).any())
        if not folded:
            break
        narrowing *= 0.7
    return BentLattice(placed, shaped, folded)
