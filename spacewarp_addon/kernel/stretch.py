"""Stretch metrics for the foot-skate warnings.

Over-stretched or shrunk lattice cells make feet skate. The principal
stretches of the deformation at a point are the singular values of its
Jacobian; their product, det J, is the volume ratio (negative where the
lattice folds over itself).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .basis import axis_basis
from .ffd import evaluate, rest_signature
from .lattice import Lattice
from .rotation import FOLD_TOLERANCE, fold_measure, from_soa, to_soa


@dataclass(frozen=True)
class StretchThresholds:
    """Principal stretch limits: below ``shrink`` or above ``stretch`` warns.

    The defaults warn where feet visibly slide: an FK foot carried by a warped
    root slides at about (stretch - 1) times the root's speed, so 15% is already
    several millimetres a frame in a walk."""

    shrink: float = 0.87
    stretch: float = 1.15

    def __post_init__(self):
        if not (0.0 < self.shrink <= 1.0 <= self.stretch):
            raise ValueError(
                f"need 0 < shrink <= 1 <= stretch, got shrink={self.shrink}, stretch={self.stretch}"
            )


@dataclass(frozen=True)
class StretchReport:
    """Stretch of the warp at a set of places (points or cells), shape (...).

    Attributes:
        max_stretch: largest principal stretch.
        min_stretch: smallest principal stretch.
        volume_ratio: det J (the smallest, for cells).
        folded: det J near zero or negative.
        stretched, shrunk: beyond the thresholds.
    """

    max_stretch: np.ndarray
    min_stretch: np.ndarray
    volume_ratio: np.ndarray
    folded: np.ndarray
    stretched: np.ndarray
    shrunk: np.ndarray

    @property
    def warns(self) -> np.ndarray:
        """True where any warning applies."""
        return self.folded | self.stretched | self.shrunk


def principal_stretches(jacobians: np.ndarray) -> np.ndarray:
    """Singular values (N, 3), largest first, of (N, 3, 3) Jacobians."""
    j = np.asarray(jacobians, dtype=float)
    if j.ndim != 3 or j.shape[1:] != (3, 3):
        raise ValueError(f"jacobians must be (N, 3, 3), got {j.shape}")
    return np.linalg.svd(j, compute_uv=False)


#: Evaluation points per cell edge of the fold test (samples**3 per cell).
FOLD_SAMPLES = 3


def folds_at(jacobians: np.ndarray) -> np.ndarray:
    """(N,) whether each of (N, 3, 3) Jacobians folds space: its determinant,
    relative to its size, at or below ``FOLD_TOLERANCE``. The one fold criterion
    of the solve's guard, Check Lattice, the overlay and the reports."""
    return fold_measure(to_soa(jacobians)) <= FOLD_TOLERANCE


#: The last Jacobians computed, per rest lattice and control points (a few
#: kept: a solve re-evaluates one lattice many times).
_FOLD_JACOBIANS: dict = {}
_KEPT = 2


def _kept(cache: dict, key: str, compute: Callable[[], np.ndarray]):
    value = cache.get(key)
    if value is None:
        if len(cache) >= _KEPT:
            cache.pop(next(iter(cache)))
        value = cache[key] = compute()
    return value


def fold_jacobians_soa(lattice: Lattice) -> np.ndarray:
    """(9, C * FOLD_SAMPLES**3) Jacobians of the warp at each cell's evaluation
    points (``cell_sample_points``, cells in C order), row-major per sample:
    what the fold test reads. Read-only (shared with later calls)."""

    def jacobians():
        soa = cell_jacobians_soa(lattice, FOLD_SAMPLES)
        soa.setflags(write=False)
        return soa

    key = (rest_signature(lattice), lattice.points.tobytes())
    return _kept(_FOLD_JACOBIANS, key, jacobians)


def cell_jacobians_soa(lattice: Lattice, samples: int) -> np.ndarray:
    """(9, C * samples**3) world Jacobians at ``cell_sample_points`` (cells in C
    order, row-major 3x3 per sample). Those points form a tensor grid of
    per-axis parameters, so the control offsets are contracted one axis at a
    time: a few small products instead of l*m*n weights per point."""
    counts = np.array(lattice.resolution)
    width = lattice.falloff * (counts - 1.0)
    offsets = (np.arange(samples) + 0.5) / samples
    bases = []
    for a in range(3):
        u = (np.arange(counts[a] - 1)[:, None] + offsets[None]).ravel()
        basis, slopes, fade, _ = axis_basis(
            u, int(counts[a]), lattice.interpolation[a], lattice.outside, width[a], True
        )
        if fade is not None and not np.allclose(fade, 1.0):  # never inside the box
            raise ValueError("cell samples must lie inside the lattice's box")
        bases.append((basis, slopes))
    (bu, su), (bv, sv), (bw, sw) = bases
    d = lattice.displacements  # (l, m, n, 3)
    contract = "ia,jb,kc,ijkd->abcd"
    partials = np.stack(
        [
            np.einsum(contract, su, bv, bw, d, optimize=True),
            np.einsum(contract, bu, sv, bw, d, optimize=True),
            np.einsum(contract, bu, bv, sw, d, optimize=True),
        ]
    )  # (3 parameters, Gu, Gv, Gw, 3 components)
    # d position_c / d x_k = delta_ck + sum_a (d disp_c / d u_a) (d u_a / d x_k)
    jac = np.einsum("aijkc,ax->ijkcx", partials, lattice.parameter_gradient, optimize=True)
    jac += np.eye(3)
    cells = counts - 1
    jac = jac.reshape(cells[0], samples, cells[1], samples, cells[2], samples, 9)
    jac = jac.transpose(0, 2, 4, 1, 3, 5, 6).reshape(-1, 9)
    return np.ascontiguousarray(jac.T)


def fold_jacobians(lattice: Lattice) -> np.ndarray:
    """(l-1, m-1, n-1, FOLD_SAMPLES**3, 3, 3) the Jacobians of ``fold_jacobians_soa``."""
    cells = tuple(c - 1 for c in lattice.resolution)
    return from_soa(fold_jacobians_soa(lattice)).reshape(*cells, FOLD_SAMPLES**3, 3, 3)


def cell_folds(lattice: Lattice, jacobians_soa: np.ndarray | None = None) -> np.ndarray:
    """(l-1, m-1, n-1) whether each cell folds at any of its evaluation points:
    ``folds_at`` on ``fold_jacobians_soa`` (or on ``jacobians_soa`` of the same
    layout, given)."""
    soa = fold_jacobians_soa(lattice) if jacobians_soa is None else jacobians_soa
    folded = fold_measure(soa) <= FOLD_TOLERANCE
    cells = tuple(c - 1 for c in lattice.resolution)
    return folded.reshape(*cells, FOLD_SAMPLES**3).any(axis=3)


def _report(jacobians: np.ndarray, thresholds: StretchThresholds) -> StretchReport:
    return _report_soa(to_soa(jacobians), thresholds)


def _report_soa(soa: np.ndarray, thresholds: StretchThresholds) -> StretchReport:
    """The stretch report of Jacobians given as (9, N) rows (row-major 3x3)."""
    largest, smallest = _extreme_stretches(soa)
    j = soa
    det = (
        j[0] * (j[4] * j[8] - j[5] * j[7])
        - j[1] * (j[3] * j[8] - j[5] * j[6])
        + j[2] * (j[3] * j[7] - j[4] * j[6])
    )
    return StretchReport(
        max_stretch=largest,
        min_stretch=smallest,
        volume_ratio=det,
        folded=fold_measure(soa) <= FOLD_TOLERANCE,  # ``folds_at``
        stretched=largest > thresholds.stretch,
        shrunk=smallest < thresholds.shrink,
    )


def _extreme_stretches(soa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(largest, smallest) principal stretches (N,) of Jacobians (9, N): the
    square roots of the extreme eigenvalues of J^T J in closed form (the
    trigonometric solution of its characteristic cubic), far faster than an
    SVD per matrix on hundreds of thousands of them."""
    col = [soa[a::3] for a in range(3)]  # column a of every J: (3, N)
    c00, c11, c22 = (np.einsum("rn,rn->n", col[a], col[a]) for a in range(3))
    c01 = np.einsum("rn,rn->n", col[0], col[1])
    c02 = np.einsum("rn,rn->n", col[0], col[2])
    c12 = np.einsum("rn,rn->n", col[1], col[2])
    q = (c00 + c11 + c22) / 3.0
    a, b, c = c00 - q, c11 - q, c22 - q
    off = c01**2 + c02**2 + c12**2
    p = np.sqrt((a**2 + b**2 + c**2 + 2.0 * off) / 6.0)
    safe = np.where(p > 0, p, 1.0)
    det_b = (a * (b * c - c12**2) - c01 * (c01 * c - c12 * c02) + c02 * (c01 * c12 - b * c02)) / (
        safe**3
    )
    phi = np.arccos(np.clip(det_b / 2.0, -1.0, 1.0)) / 3.0
    largest = q + 2.0 * p * np.cos(phi)
    smallest = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return np.sqrt(np.maximum(largest, 0.0)), np.sqrt(np.maximum(smallest, 0.0))


def point_stretch(
    lattice: Lattice, points: np.ndarray, thresholds: StretchThresholds = StretchThresholds()
) -> StretchReport:
    """Stretch of the warp at world points (N, 3); every field is (N,)."""
    _, jac = evaluate(lattice, points, jacobian=True)
    return _report(jac, thresholds)


def cell_sample_points(lattice: Lattice, samples: int = 3) -> np.ndarray:
    """Rest-space sample points inside every cell, world space,
    shape (l-1, m-1, n-1, samples**3, 3): a regular grid at the centres of
    ``samples`` equal slices of each cell edge."""
    res = np.array(lattice.resolution)
    offsets = (np.arange(samples) + 0.5) / samples
    local = np.stack(np.meshgrid(offsets, offsets, offsets, indexing="ij"), -1).reshape(-1, 3)
    cells = np.stack(np.meshgrid(*[np.arange(c - 1) for c in res], indexing="ij"), -1).reshape(
        -1, 1, 3
    )
    u = (cells + local[None]).reshape(-1, 3)
    grid_local = lattice.grid_start + u * lattice.grid_step
    m = lattice.matrix_world
    world = grid_local @ m[:3, :3].T + m[:3, 3]
    return world.reshape(*(res - 1), samples**3, 3)


def cell_stretch(
    lattice: Lattice,
    thresholds: StretchThresholds = StretchThresholds(),
    samples: int = FOLD_SAMPLES,
) -> StretchReport:
    """Stretch per lattice cell, every field shaped (l-1, m-1, n-1).

    Each cell is sampled on a ``samples``^3 grid inside it; a cell reports its
    largest and smallest principal stretch and smallest volume ratio over
    those samples, and is folded if any sample is (``cell_folds``: at the
    default ``FOLD_SAMPLES``, exactly the pin solve's fold test).
    """
    shape = tuple(c - 1 for c in lattice.resolution)
    soa = fold_jacobians_soa(lattice) if samples == FOLD_SAMPLES else None
    soa = cell_jacobians_soa(lattice, samples) if soa is None else soa
    per_sample = _report_soa(soa, thresholds)
    k = samples**3

    def per_cell(values: np.ndarray, reduce: Callable[..., np.ndarray]):
        return reduce(values.reshape(-1, k), axis=1).reshape(shape)

    return StretchReport(
        max_stretch=per_cell(per_sample.max_stretch, np.max),
        min_stretch=per_cell(per_sample.min_stretch, np.min),
        volume_ratio=per_cell(per_sample.volume_ratio, np.min),
        # The one fold test, on its own samples (the same points by default).
        folded=cell_folds(lattice)
        if samples == FOLD_SAMPLES
        else per_cell(per_sample.folded, np.any),
        stretched=per_cell(per_sample.stretched, np.any),
        shrunk=per_cell(per_sample.shrunk, np.any),
    )
