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
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .ffd import Factors, evaluate
from .lattice import Lattice
from .stretch import cell_folds, fold_jacobians_soa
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
#: Bisection steps for the largest share of a change that folds no cell.
FOLD_STEPS = 12
#: Solves at most, each from where the last one's unfolding share left off.
ITERATIONS = 8
#: Smoothness added per step to the edges of a cell the change would fold.
STIFFEN = 10.0
#: Share of the largest unfolding step a solution takes: short of the edge.
EDGE = 0.95
#: Solving again stops once a step meets less than this share more of the pins.
PROGRESS = 0.02
#: Share of the largest unfolding step taken before solving again: room for
#: the next step to turn the nearly folded cells back.
MARGIN = 0.8


def weight_rows(
    lattice: Lattice, points: np.ndarray, slopes: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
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


def grid_laplacian(resolution: Sequence[int]) -> np.ndarray:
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
        damping: share of the first linear change applied (1: all; less where
            the full change folded a cell, and the rest was spread by further
            solves).
        folded: whether a cell of the lattice folds (``cell_folds``) even so
            (only where it did before).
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
    """Which cells a change of the offsets folds, for any share of it: the
    Jacobian at every cell's evaluation points (``fold_jacobians_soa``) is
    linear in the offsets, so both parts are computed once and each trial is
    the one fold test (``cell_folds``) on their sum."""

    def __init__(self, lattice: Lattice, change: np.ndarray):
        self.lattice = lattice
        self.base = fold_jacobians_soa(lattice)
        moved = fold_jacobians_soa(replace(lattice, points=lattice.rest_points + change))
        self.step = moved - np.eye(3).reshape(9, 1)

    def cells(self, share: float) -> np.ndarray:
        """(l-1, m-1, n-1) cells folded with ``share`` of the change."""
        return cell_folds(self.lattice, self.base + share * self.step)

    def folds(self, share: float) -> bool:
        return bool(self.cells(share).any())

    def largest_share(self) -> float:
        """The largest share of the change that folds no cell (bisection)."""
        low, high = 0.0, 1.0
        for _ in range(FOLD_STEPS):
            middle = (low + high) / 2.0
            low, high = (low, middle) if self.folds(middle) else (middle, high)
        return low


def _cell_edges(resolution: Sequence[int], cells: np.ndarray) -> np.ndarray:
    """(P, P) graph Laplacian of the lattice's axis edges weighted by how many of
    the given (l-1, m-1, n-1) cells (grown by one: the cubic's reach) each
    edge's points are corners of: stiffening it moves those points together."""
    grown = np.zeros(tuple(resolution))
    for i, j, k in np.argwhere(cells):
        grown[max(i - 1, 0) : i + 3, max(j - 1, 0) : j + 3, max(k - 1, 0) : k + 3] += 1.0
    index = np.arange(grown.size).reshape(grown.shape)
    flat = grown.ravel()
    laplacian = np.zeros((grown.size, grown.size))
    for axis in range(3):
        a = np.take(index, range(index.shape[axis] - 1), axis=axis).ravel()
        b = np.take(index, range(1, index.shape[axis]), axis=axis).ravel()
        weight = np.minimum(flat[a], flat[b])
        np.add.at(laplacian, (a, a), weight)
        np.add.at(laplacian, (b, b), weight)
        np.add.at(laplacian, (a, b), -weight)
        np.add.at(laplacian, (b, a), -weight)
    return laplacian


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


def _linear_change(lattice: Lattice, pins: Pins, metric: np.ndarray, cell: float):
    """The (l, m, n, 3) change of the offsets that meets the pins to first order
    with the least cost under the (P, P) inverse ``metric``."""
    rows, rhs, weights = _system(lattice, pins, cell)
    spread = metric @ rows.T  # (P, R)
    return (spread @ _weighted_inverse(rows @ spread, weights, rhs)).reshape(lattice.points.shape)


def solve_pins(
    lattice: Lattice,
    pins: Pins,
    smooth: float = SMOOTH,
    ridge: float = RIDGE,
    bend: float = 0.0,
    iterations: int = ITERATIONS,
) -> PinSolution:
    """The lattice changed the least and most smoothly so that it meets ``pins``
    (``PinSolution``), starting from its own offsets; ``bend`` weighs second
    differences (see ``BENDING``).

    Where the whole change would fold a cell, as much of it as folds none is
    taken, the points of the cells that would fold are stiffened, and the rest
    is solved again from there (at most ``iterations`` times): large changes
    spread over the lattice instead of being scaled back."""
    resolution = tuple(lattice.resolution)
    cell = float((lattice.box_size / (np.array(resolution) - 1)).min())
    metric = _inverse_metric(resolution, smooth, ridge, bend)
    stiffness = np.zeros((int(np.prod(resolution)),) * 2)
    current, best, best_miss, first_share = lattice, lattice, np.inf, 1.0
    for step in range(max(int(iterations), 1)):
        change = _linear_change(current, pins, metric, cell)
        guard = _FoldGuard(current, change)
        if step == 0:
            folded_before = guard.folds(0.0)
        last = step == iterations - 1
        largest = 1.0 if folded_before or not guard.folds(1.0) else guard.largest_share()
        # Nearly the whole unfolding share is a candidate (a cell at the very edge
        # of folding has lost its orientation); the next step starts shorter.
        taken = largest if largest >= 1.0 else EDGE * largest
        candidate = current.with_points(current.points + taken * change)
        if step == 0:
            first_share, best = taken, candidate
            if largest >= 1.0:  # met at once: the guard's own test of it holds
                residuals = np.linalg.norm(evaluate(best, pins.points) - pins.targets, axis=1)
                turns = _turn_residuals(best, pins)
                return PinSolution(best, residuals, turns, 1.0, guard.folds(1.0))
            best_miss = _miss(candidate, pins, cell)
        elif not guard.folds(taken) or folded_before:
            miss = _miss(candidate, pins, cell)
            if miss > (1.0 - PROGRESS) * best_miss:
                break  # stiffening no longer buys anything
            best, best_miss = candidate, miss
        if largest >= 1.0 or last:
            break
        current = current.with_points(current.points + MARGIN * largest * change)
        # Stiffen where the rest of the change would fold, and spread it elsewhere.
        stiffness += STIFFEN * (smooth + bend) * _cell_edges(resolution, guard.cells(1.0))
        metric = _stiffened_metric(resolution, smooth, ridge, bend, stiffness)
    current = best
    folded = bool(cell_folds(current).any())
    if folded and not folded_before:  # round-off at the edge of the bisection
        current = lattice.with_points(lattice.points + 0.99 * (current.points - lattice.points))
        folded = bool(cell_folds(current).any())
    residuals = np.linalg.norm(evaluate(current, pins.points) - pins.targets, axis=1)
    return PinSolution(current, residuals, _turn_residuals(current, pins), first_share, folded)


def _miss(lattice: Lattice, pins: Pins, cell: float) -> float:
    """Weighted sum of the squares of what the pins' equations still ask."""
    _, rhs, weights = _system(lattice, pins, cell)
    return float(weights @ np.einsum("ij,ij->i", rhs, rhs))


def _stiffened_metric(
    resolution: Sequence[int], smooth: float, ridge: float, bend: float, stiffness: np.ndarray
) -> np.ndarray:
    """(P, P) inverse of the metric with ``stiffness`` (P, P) added."""
    laplacian = grid_laplacian(resolution)
    metric = ridge * np.eye(len(laplacian)) + smooth * laplacian + bend * laplacian @ laplacian
    return np.linalg.inv(metric + stiffness)
