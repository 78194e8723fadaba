"""Direct manipulation of the lattice (Hsu, Hughes and Kaufman 1992): the FFD
is linear in its control point offsets, so "this source point goes to that
target" is one linear equation per axis in the offsets, and "its axes turn to
these" nine more through the Jacobian.

The solve finds the smallest and smoothest change of the offsets that meets
the pins: minimise ``dD^T Q dD`` with ``Q = ridge I + smooth L (+ bend L^2)``
(L the grid's graph Laplacian: neighbouring points move together) subject to
the pins, in
closed form ``dD = Q^-1 A^T (A Q^-1 A^T + eps W^-1)^-1 r``. Pins that agree
are met to round-off; pins that ask one point of space to go two places are
met in the least-squares sense of their weights. Offsets that would fold a
cell are scaled back until none does.

Shapes: points and targets (K, 3) world; rotations (K, 3, 3); offsets
(l, m, n, 3) world; weight rows (K, P) with P = l m n control points in C order.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .ffd import Factors, evaluate
from .lattice import Lattice
from .rotation import FOLD_TOLERANCE, fold_measure, to_soa
from .stretch import cell_sample_points
from .warp import warp_matrices

#: Weights of smoothness (neighbours move together) and of the size of the
#: change: as much of one as of the other keeps a pin's change local (it dies
#: off over a cell or two) and smooth, not a shift of the whole lattice.
SMOOTH = 1.0
RIDGE = 1.0
#: For large, global changes (a path to follow) bending dominates instead: the
#: second differences of the offsets, which cost nothing for a shift, a turn
#: or a scale of the whole, so that cross-sections turn rigidly with the path
#: instead of shearing until they fold.
BENDING = {"smooth": 0.1, "ridge": 0.01, "bend": 1.0}
#: Regularisation of the pins' own system, relative to its scale: pins that
#: agree are met to about this share of their distance.
EPSILON = 1e-12
#: Directions of the pins' system below this share of its largest eigenvalue
#: are null (repeated or dependent pins), not tiny.
NULL_SHARE = 1e-10
#: Damping steps tried when the full change folds a cell.
FOLD_STEPS = 12


def weight_rows(lattice: Lattice, points: np.ndarray, slopes: bool = False):
    """(K, P) weights of every control point's offset in the displacement of
    world ``points`` (K, 3); with ``slopes`` also (K, 3, P), their derivatives
    along the world axes (row k: d weight / d x_k)."""
    xyz = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 3).T)
    factors = Factors(lattice, lattice.parameters_soa(xyz), slopes)
    l, m, n = lattice.resolution
    count = xyz.shape[1]
    bu, pairs = factors.basis_u, factors.pairs[0]
    rows = (bu[:, None, :] * pairs[None]).reshape(l * m * n, count)
    if not slopes:
        return (rows * factors.fade if factors.fade is not None else rows).T
    du, dv, dw = factors.slopes
    bv_bw = pairs.reshape(m, n, count)
    bu_bw = factors.pairs[1].reshape(l, n, count)
    bu_bv = factors.pairs[2].reshape(l, m, count)
    partial = np.empty((3, l, m, n, count))  # d rows / d u_a
    partial[0] = du[:, None, None, :] * bv_bw[None]
    partial[1] = dv[None, :, None, :] * bu_bw[:, None]
    partial[2] = dw[None, None, :, :] * bu_bv[:, :, None]
    partial = partial.reshape(3, l * m * n, count)
    if factors.fade is not None:
        partial = partial * factors.fade + rows[None] * factors.fade_slopes[:, None, :]
        rows = rows * factors.fade
    # d / d x_k = sum_a (d u_a / d x_k) d / d u_a
    world = np.einsum("ak,apn->nkp", lattice.parameter_gradient, partial)
    return rows.T, world


@functools.lru_cache(maxsize=16)
def _inverse_metric(resolution: tuple, smooth: float, ridge: float, bend: float) -> np.ndarray:
    """(P, P) inverse of ``ridge I + smooth L + bend L^2``, once per resolution."""
    count = int(np.prod(resolution))
    laplacian = grid_laplacian(resolution)
    metric = ridge * np.eye(count) + smooth * laplacian + bend * laplacian @ laplacian
    return np.linalg.inv(metric)


def grid_laplacian(resolution) -> np.ndarray:
    """(P, P) graph Laplacian of a lattice's points joined to their axis neighbours."""
    l, m, n = resolution
    index = np.arange(l * m * n).reshape(l, m, n)
    laplacian = np.zeros((l * m * n, l * m * n))
    for axis in range(3):
        a = np.take(index, range(index.shape[axis] - 1), axis=axis).ravel()
        b = np.take(index, range(1, index.shape[axis]), axis=axis).ravel()
        np.add.at(laplacian, (a, a), 1.0)
        np.add.at(laplacian, (b, b), 1.0)
        np.add.at(laplacian, (a, b), -1.0)
        np.add.at(laplacian, (b, a), -1.0)
    return laplacian


@dataclass(frozen=True)
class Pins:
    """Pins on world points: ``points`` (K, 3) go to ``targets`` (K, 3), with
    ``weights`` (K,); optionally their axes ``rotations`` (K, 3, 3) (the
    source's) turn to ``target_rotations`` (K, 3, 3) where ``oriented`` (K,)."""

    points: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    rotations: np.ndarray | None = None
    target_rotations: np.ndarray | None = None
    oriented: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class PinSolution:
    """A solved lattice and how well it meets its pins.

    Attributes:
        lattice: the lattice with the solved offsets.
        residuals: (K,) world distance of each pinned point from its target.
        turn_residuals: (K,) degrees between the pinned axes and their target
            (0 where not oriented).
        damping: share of the solved change applied (1: all; less where the
            full change folded a cell).
        folded: whether the lattice folds even so (only where it did before).
    """

    lattice: Lattice
    residuals: np.ndarray
    turn_residuals: np.ndarray
    damping: float
    folded: bool


def _system(lattice: Lattice, pins: Pins, length: float):
    """Rows (R, P), right-hand sides (R, 3) and row weights (R,) of the pins'
    equations for the change of the offsets from ``lattice``'s own."""
    oriented = pins.oriented is not None and bool(np.any(pins.oriented))
    if oriented:
        rows, slopes = weight_rows(lattice, pins.points, slopes=True)
    else:
        rows = weight_rows(lattice, pins.points)
    moved = evaluate(lattice, pins.points)
    parts = [(rows, pins.targets - moved, pins.weights)]
    if oriented:
        chosen = np.flatnonzero(pins.oriented)
        _, jac = evaluate(lattice, pins.points[chosen], jacobian=True)
        # Axes turn as the Jacobian carries them: J R_source = R_target, so
        # J = R_target R_source^T; row k of dJ[c, k] is d weights / d x_k.
        wanted = pins.target_rotations[chosen] @ np.swapaxes(pins.rotations[chosen], 1, 2)
        change = wanted - jac  # (k, c, world axis)
        # Dimensionless rows scaled by a length to weigh like positions.
        rows_turn = slopes[chosen].reshape(-1, rows.shape[1]) * length
        rhs_turn = np.swapaxes(change, 1, 2).reshape(-1, 3) * length
        parts.append((rows_turn, rhs_turn, np.repeat(pins.weights[chosen], 3)))
    return (np.concatenate([p[i] for p in parts]) for i in range(3))


def _turn_residuals(lattice: Lattice, pins: Pins) -> np.ndarray:
    out = np.zeros(len(pins))
    if pins.oriented is None or not np.any(pins.oriented):
        return out
    chosen = np.flatnonzero(pins.oriented)
    frames = np.tile(np.eye(4), (len(chosen), 1, 1))
    frames[:, :3, :3], frames[:, :3, 3] = pins.rotations[chosen], pins.points[chosen]
    turned = warp_matrices(lattice, frames).matrices[:, :3, :3]
    cos = (np.einsum("kij,kij->k", turned, pins.target_rotations[chosen]) - 1.0) / 2.0
    out[chosen] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


class _FoldGuard:
    """Whether a change of the offsets folds a cell, for any share of it: the
    Jacobian at every cell's sample points is linear in the offsets, so both
    parts are computed once and each trial is a determinant per sample."""

    def __init__(self, lattice: Lattice, change: np.ndarray):
        samples = cell_sample_points(lattice, 3).reshape(-1, 3)
        _, self.base = evaluate(lattice, samples, jacobian=True)
        _, moved = evaluate(lattice.with_displacements(change), samples, jacobian=True)
        self.step = moved - np.eye(3)

    def folds(self, share: float) -> bool:
        jacobians = self.base + share * self.step
        return bool((fold_measure(to_soa(jacobians)) <= FOLD_TOLERANCE).any())


def _weighted_inverse(gram: np.ndarray, weights: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``(gram + eps W^-1)^-1 rhs`` for the pins' (R, R) ``gram`` and row weights
    (R,), computed as ``W^1/2 (W^1/2 gram W^1/2 + eps I)^+ W^1/2 rhs``: where pins
    repeat a row (one point asked to go two places) the whitened gram is
    singular, and its null directions, which change no offset, are dropped
    instead of amplified by 1/eps (whose round-off would then favour one pin)."""
    root = np.sqrt(np.maximum(weights, 1e-12))
    whitened = root[:, None] * gram * root[None, :]
    values, vectors = np.linalg.eigh(whitened)
    scale = max(float(values.max(initial=0.0)), 1e-300)
    kept = values > NULL_SHARE * scale
    inverse = np.zeros_like(values)
    inverse[kept] = 1.0 / (values[kept] + EPSILON * scale)
    return root[:, None] * (vectors @ (inverse[:, None] * (vectors.T @ (root[:, None] * rhs))))


def solve_pins(
    lattice: Lattice,
    pins: Pins,
    smooth: float = SMOOTH,
    ridge: float = RIDGE,
    bend: float = 0.0,
) -> PinSolution:
    """The lattice changed the least and most smoothly so that it meets ``pins``
    (``PinSolution``), starting from its own offsets; ``bend`` weighs second
    differences (see ``BENDING``)."""
    shape = lattice.points.shape
    cell = float((lattice.box_size / (np.array(lattice.resolution) - 1)).min())
    rows, rhs, weights = _system(lattice, pins, cell)
    spread = _inverse_metric(tuple(lattice.resolution), smooth, ridge, bend) @ rows.T  # (P, R)
    change = (spread @ _weighted_inverse(rows @ spread, weights, rhs)).reshape(shape)
    guard = _FoldGuard(lattice, change)
    damping = 1.0
    if not guard.folds(0.0) and guard.folds(1.0):
        # The largest share of the change that folds no cell (bisection).
        low, high = 0.0, 1.0
        for _ in range(FOLD_STEPS):
            middle = (low + high) / 2.0
            low, high = (low, middle) if guard.folds(middle) else (middle, high)
        damping = low
    solved = lattice.with_points(lattice.points + damping * change)
    residuals = np.linalg.norm(evaluate(solved, pins.points) - pins.targets, axis=1)
    folded = guard.folds(damping)
    return PinSolution(solved, residuals, _turn_residuals(solved, pins), damping, folded)
