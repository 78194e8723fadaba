"""The FFD lattice: its rest grid, its deformed control points, and enclosing boxes.

Conventions follow Blender's lattice objects. The rest points form a uniform
grid in the lattice's *local* space (``grid_start + index * grid_step`` per
axis) that ``matrix_world`` maps to world space. A lattice added from the UI
spans -0.5..0.5 locally, but not every lattice does, so the parameter space is
always taken from the grid itself. Control points are stored in *world* space,
shape (l, m, n, 3), indexed [u, v, w].
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .basis import INTERPOLATIONS, OUTSIDE_MODES
from .errors import InputError


def _as_interpolation(value: str | Sequence[str]) -> tuple[str, str, str]:
    names = (value,) * 3 if isinstance(value, str) else tuple(value)
    if len(names) != 3:
        raise ValueError(f"interpolation needs one name or three, got {value!r}")
    for name in names:
        if name not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {name!r}")
    return names


def _check_finite(name: str, array: np.ndarray) -> None:
    # InputError: a lattice object scaled to infinity, or points a script set to NaN.
    if not np.all(np.isfinite(array)):
        raise InputError(f"{name} holds non-finite values (NaN or infinity)")


@dataclass(frozen=True, eq=False)
class Lattice:
    """A free-form deformation lattice.

    Attributes:
        matrix_world: (4, 4) affine map from lattice-local to world space.
        grid_start: (3,) local coordinates of rest point [0, 0, 0].
        grid_step: (3,) local spacing of the rest grid per axis, non-zero.
        points: (l, m, n, 3) deformed control points, world space.
        interpolation: per-axis interpolation names (see ``basis.INTERPOLATIONS``).
        outside: how points outside the box are treated (``basis.OUTSIDE_MODES``).
        falloff: width of the fading border for ``FALLOFF``, as a fraction of
            the box size along each axis.
    """

    matrix_world: np.ndarray
    grid_start: np.ndarray
    grid_step: np.ndarray
    points: np.ndarray
    interpolation: tuple[str, str, str] = ("BEZIER",) * 3
    outside: str = "CLAMP"
    falloff: float = 0.25
    _inverse: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        set_ = object.__setattr__
        matrix = np.array(self.matrix_world, dtype=float)
        if matrix.shape != (4, 4):
            raise ValueError(f"matrix_world must be (4, 4), got {matrix.shape}")
        _check_finite("matrix_world", matrix)
        # np.allclose's tolerances, without its per-call cost (every edit builds one).
        if (np.abs(matrix[3] - (0.0, 0.0, 0.0, 1.0)) > (1e-8, 1e-8, 1e-8, 1e-5 + 1e-8)).any():
            raise ValueError("matrix_world must be affine (last row 0, 0, 0, 1)")
        points = np.array(self.points, dtype=float)
        if points.ndim != 4 or points.shape[3] != 3:
            raise ValueError(f"points must be (l, m, n, 3), got {points.shape}")
        if min(points.shape[:3]) < 2:
            raise ValueError(
                f"lattice resolution must be at least 2 per axis, got {points.shape[:3]}"
            )
        _check_finite("points", points)
        start = np.array(self.grid_start, dtype=float).reshape(-1)
        step = np.array(self.grid_step, dtype=float).reshape(-1)
        if start.shape != (3,) or step.shape != (3,):
            raise ValueError("grid_start and grid_step must each hold 3 values")
        _check_finite("grid_start", start)
        _check_finite("grid_step", step)
        extent = np.abs(step) * (np.array(points.shape[:3]) - 1)
        size = np.linalg.norm(matrix[:3, :3] * extent, axis=0)
        scale = max(float(size.max()), float(np.abs(matrix[:3, 3]).max()), 1.0)
        # InputError: what a lattice object scaled to 0 along an axis gives.
        if np.any(size <= 1e-12 * scale):
            raise InputError(f"the lattice box has zero size along an axis (sizes {size})")
        linear = matrix[:3, :3] * extent
        if abs(np.linalg.det(linear)) <= 1e-12 * np.prod(size):
            raise InputError("the lattice box is flat: matrix_world is singular")
        if self.outside not in OUTSIDE_MODES:
            raise ValueError(f"outside must be one of {OUTSIDE_MODES}, got {self.outside!r}")
        if not (np.isfinite(self.falloff) and self.falloff > 0):
            raise ValueError(f"falloff must be a positive fraction, got {self.falloff!r}")
        for name, value in (
            ("matrix_world", matrix),
            ("grid_start", start),
            ("grid_step", step),
            ("points", points),
        ):
            value.setflags(write=False)
            set_(self, name, value)
        set_(self, "interpolation", _as_interpolation(self.interpolation))
        inverse = np.linalg.inv(matrix)
        inverse.setflags(write=False)
        set_(self, "_inverse", inverse)

    # -- construction -------------------------------------------------------

    @classmethod
    def from_box(
        cls,
        center: Sequence[float] | np.ndarray,
        size: Sequence[float] | np.ndarray,
        orientation: np.ndarray | None = None,
        resolution: Sequence[int] = (4, 4, 4),
        interpolation: str | Sequence[str] = "BEZIER",
        **options,
    ) -> Lattice:
        """An undeformed lattice over a box.

        ``center`` (3,) and ``size`` (3,) are in world units; ``orientation`` is
        a (3, 3) rotation whose columns are the box axes in world space
        (identity by default). The local grid spans -0.5..0.5 like a lattice
        added from Blender's UI, and ``matrix_world`` carries the size.
        """
        resolution = _as_resolution(resolution)
        rotation = np.eye(3) if orientation is None else np.asarray(orientation, float)
        if rotation.shape != (3, 3):
            raise ValueError(f"orientation must be (3, 3), got {rotation.shape}")
        _check_finite("orientation", rotation)
        if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) or (
            np.linalg.det(rotation) < 0
        ):
            raise ValueError("orientation must be a proper rotation (orthonormal, det +1)")
        size = np.asarray(size, dtype=float).reshape(-1)
        if size.shape != (3,):
            raise ValueError(f"size must hold 3 values, got {size.shape}")
        _check_finite("size", size)
        if np.any(size <= 0):
            raise ValueError(f"the lattice box has zero size along an axis (size {size})")
        matrix = np.eye(4)
        matrix[:3, :3] = rotation * size
        matrix[:3, 3] = np.asarray(center, dtype=float).reshape(3)
        start = np.full(3, -0.5)
        step = 1.0 / (np.array(resolution) - 1.0)
        rest = rest_grid(matrix, start, step, resolution)
        return cls(matrix, start, step, rest, interpolation, **options)

    @classmethod
    def enclosing(
        cls,
        points: np.ndarray | Sequence,
        orientation: np.ndarray | None = None,
        padding: float = 0.1,
        min_thickness: float = 0.1,
        min_size: float = 1e-3,
        resolution: Sequence[int] = (4, 4, 4),
        interpolation: str | Sequence[str] = "BEZIER",
        **options,
    ) -> Lattice:
        """The undeformed lattice that encloses ``points`` (N, 3), world space.

        The box is axis-aligned, or aligned with ``orientation`` (a (3, 3)
        rotation, columns = box axes), e.g. a character's root at the first
        frame. Each side is padded by ``padding`` times the box's extent along
        that axis. No side is thinner than ``min_thickness`` times the longest
        side, nor than ``min_size`` world units, so flat motion (a walk on the
        ground) and a single still point still get a box with volume.
        """
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"points must be (N, 3) with N >= 1, got {pts.shape}")
        _check_finite("points", pts)
        if padding < 0 or min_thickness < 0 or min_size <= 0:
            raise ValueError("padding and min_thickness must be >= 0 and min_size > 0")
        rotation = np.eye(3) if orientation is None else np.asarray(orientation, float)
        local = pts @ rotation
        low, high = local.min(axis=0), local.max(axis=0)
        extent = high - low
        extent = np.maximum(extent, max(min_thickness * extent.max(), min_size))
        size = extent * (1.0 + 2.0 * padding)
        center = rotation @ ((low + high) / 2.0)
        return cls.from_box(center, size, rotation, resolution, interpolation, **options)

    def with_points(self, points: np.ndarray | Sequence) -> Lattice:
        """The same rest lattice with other deformed control points (l, m, n, 3), world."""
        return replace(self, points=points)

    def with_displacements(self, displacements: np.ndarray) -> Lattice:
        """The same rest lattice with control points moved by (l, m, n, 3) world offsets."""
        return replace(self, points=self.rest_points + np.asarray(displacements, float))

    # -- derived quantities -------------------------------------------------

    @property
    def resolution(self) -> tuple[int, int, int]:
        return tuple(int(c) for c in self.points.shape[:3])

    @functools.cached_property
    def rest_points(self) -> np.ndarray:
        """(l, m, n, 3) rest grid in world space (read-only, computed once)."""
        grid = rest_grid(self.matrix_world, self.grid_start, self.grid_step, self.resolution)
        grid.setflags(write=False)
        return grid

    @property
    def displacements(self) -> np.ndarray:
        """(l, m, n, 3) control point offsets from the rest grid, world space."""
        return self.points - self.rest_points

    @property
    def box_corner_local(self) -> np.ndarray:
        """(3,) local coordinates of the box's low corner (it may be the high one
        where a grid step is negative)."""
        return self.grid_start

    @property
    def box_extent_local(self) -> np.ndarray:
        """(3,) signed local extent of the box along each axis."""
        return self.grid_step * (np.array(self.resolution) - 1)

    @property
    def box_size(self) -> np.ndarray:
        """(3,) world lengths of the box's edges."""
        return np.linalg.norm(self.matrix_world[:3, :3] * self.box_extent_local, axis=0)

    @property
    def box_center(self) -> np.ndarray:
        """(3,) world position of the box's centre."""
        local = self.grid_start + self.box_extent_local / 2.0
        return self.matrix_world[:3, :3] @ local + self.matrix_world[:3, 3]

    @property
    def diagonal(self) -> float:
        """World length of the box's diagonal (the scale for tolerances)."""
        return float(np.linalg.norm(self.box_size))

    @property
    def parameter_gradient(self) -> np.ndarray:
        """(3, 3) derivative of index-space parameters with respect to world
        position: row a is d u_a / d x."""
        return self._inverse[:3, :3] / self.grid_step[:, None]

    def parameters(self, points: np.ndarray) -> np.ndarray:
        """Index-space parameters (N, 3) of world points (N, 3): the box spans
        0 .. count - 1 on each axis."""
        return self.parameters_soa(as_points(points).T).T

    def parameters_soa(self, xyz: np.ndarray) -> np.ndarray:
        """Index-space parameters (3, N) of world points given as (3, N) rows x, y, z."""
        offset = (self._inverse[:3, 3] - self.grid_start) / self.grid_step
        u = self.parameter_gradient @ xyz
        u += offset[:, None]
        return u

    def outside_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) world distance of each point from the rest box; 0 inside."""
        return self.outside_distance_soa(self.parameters_soa(as_points(points).T))

    def outside_distance_soa(self, u: np.ndarray) -> np.ndarray:
        """(N,) world distance from the rest box of points with parameters u (3, N)."""
        last = np.array(self.resolution, dtype=float)[:, None] - 1.0
        overshoot = u - np.clip(u, 0.0, last)
        world = (self.matrix_world[:3, :3] * self.grid_step) @ overshoot
        return np.sqrt(np.einsum("ij,ij->j", world, world))


def rest_grid(
    matrix_world: np.ndarray,
    grid_start: np.ndarray,
    grid_step: np.ndarray,
    resolution: Sequence[int],
) -> np.ndarray:
    """(l, m, n, 3) world positions of a uniform local grid."""
    matrix = np.asarray(matrix_world, dtype=float)
    local = np.moveaxis(np.indices(tuple(resolution), dtype=float), 0, -1) * grid_step + grid_start
    return local @ matrix[:3, :3].T + matrix[:3, 3]


def _as_resolution(resolution: Sequence[int]) -> tuple[int, int, int]:
    res = tuple(int(r) for r in np.broadcast_to(np.asarray(resolution), (3,)))
    if min(res) < 2:
        raise ValueError(f"lattice resolution must be at least 2 per axis, got {res}")
    return res


def as_points(points: np.ndarray | Sequence) -> np.ndarray:
    """``points`` as a finite float (N, 3) array; ValueError otherwise."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    _check_finite("points", pts)
    return pts
