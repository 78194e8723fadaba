"""Warping whole transforms: world matrices in, warped world matrices out.

Following the paper, the translation of each matrix goes through the FFD and
its axes are deformed by the Jacobian there, then orthogonalized; the original
scale is kept. With the nearest rotation Q = polar(J) this is ``Q @ M3``, since
polar(J R) = polar(J) R: the axes' lengths (scale) and their angles in the
control's own frame stay exactly as they were.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .ffd import CHUNK, Factors, FFDWeights, apply_factors, offset_operands
from .lattice import Lattice
from .rotation import (
    FOLD_TOLERANCE,
    fold_measure,
    from_soa,
    gram_schmidt_rotation,
    matmul_soa,
    polar_rotation_soa,
)


@dataclass(frozen=True)
class WarpedMatrices:
    """The result of a matrix warp, for N input matrices.

    Attributes:
        matrices: (N, 4, 4) warped world matrices.
        folded: (N,) True where the lattice folds (det J <= 0 or near zero):
            the rotation there is the nearest proper one, and unreliable.
        outside_distance: (N,) world distance of each input position from the
            rest box; 0 inside.
    """

    matrices: np.ndarray
    folded: np.ndarray
    outside_distance: np.ndarray

    @property
    def outside(self) -> np.ndarray:
        """(N,) True where the input position lies outside the rest box."""
        return self.outside_distance > 0.0


def _as_matrices(matrices: np.ndarray) -> np.ndarray:
    m = np.asarray(matrices, dtype=float)
    if m.ndim != 3 or m.shape[1:] != (4, 4):
        raise ValueError(f"matrices must be (N, 4, 4), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("matrices hold non-finite values (NaN or infinity)")
    return m


def _check_keep_axis(keep_axis: int | None):
    if keep_axis not in (None, 0, 1, 2):
        raise ValueError(f"keep_axis must be None, 0, 1 or 2, got {keep_axis!r}")


def _linear_soa(matrices: np.ndarray) -> np.ndarray:
    """The 3x3 parts of (N, 4, 4) matrices as (9, N)."""
    return np.ascontiguousarray(matrices[:, :3, :3].reshape(-1, 9).T)


def _warped_linear(linear_soa: np.ndarray, jacobians_soa: np.ndarray, keep_axis: int | None):
    """New 3x3 parts (9, N) from the original ones and the Jacobians (9, N),
    and the (N,) fold mask."""
    if keep_axis is None:
        rotations, folded = polar_rotation_soa(jacobians_soa)
        return matmul_soa(rotations, linear_soa), folded
    folded = fold_measure(jacobians_soa) <= FOLD_TOLERANCE
    linear = from_soa(linear_soa)
    scale = np.linalg.norm(linear, axis=1)  # column lengths (N, 3)
    mirrored = np.linalg.det(linear) < 0
    scale[mirrored, 2] *= -1.0
    safe = np.where(scale != 0, scale, 1.0)
    axes = from_soa(jacobians_soa) @ (linear / safe[:, None, :])
    rotated = gram_schmidt_rotation(axes, keep_axis) * scale[:, None, :]
    return np.ascontiguousarray(rotated.reshape(-1, 9).T), folded


def _assemble(matrices: np.ndarray, positions_soa: np.ndarray, linear_soa: np.ndarray):
    out = matrices.copy()
    out[:, :3, 3] = positions_soa.T
    out[:, :3, :3] = linear_soa.T.reshape(-1, 3, 3)
    return out


def warp_matrices(
    lattice: Lattice, matrices: np.ndarray, keep_axis: int | None = None
) -> WarpedMatrices:
    """Warp (N, 4, 4) world matrices through the lattice.

    ``keep_axis`` None orthogonalizes the deformed axes as the nearest rotation
    (polar decomposition); 0, 1 or 2 keeps that axis's deformed direction
    exactly (Gram-Schmidt from it), for bones whose aim matters.
    """
    _check_keep_axis(keep_axis)
    m = _as_matrices(matrices)
    n = len(m)
    xyz = np.ascontiguousarray(m[:, :3, 3].T)
    linear = _linear_soa(m)
    positions = np.empty((3, n))
    new_linear = np.empty((9, n))
    folded = np.empty(n, dtype=bool)
    outside = np.empty(n)
    operands = offset_operands(lattice)
    for s in range(0, n, CHUNK):
        part = slice(s, s + CHUNK)
        u = lattice.parameters_soa(xyz[:, part])
        d, j = apply_factors(lattice, operands, Factors(lattice, u, True))
        np.add(xyz[:, part], d, out=positions[:, part])
        new_linear[:, part], folded[part] = _warped_linear(linear[:, part], j, keep_axis)
        outside[part] = lattice.outside_distance_soa(u)
    return WarpedMatrices(_assemble(m, positions, new_linear), folded, outside)


class MatrixWarp:
    """A fixed set of (N, 4, 4) world matrices prepared for repeated warps.

    The samples of a warp do not move while the animator edits the lattice,
    and the FFD is linear in the control points, so the weights are computed
    once here and each ``warp(lattice)`` is one matrix product plus the
    orthogonalization.
    """

    def __init__(self, lattice: Lattice, matrices: np.ndarray, keep_axis: int | None = None):
        _check_keep_axis(keep_axis)
        self.matrices = _as_matrices(matrices).copy()
        self.keep_axis = keep_axis
        self._linear = _linear_soa(self.matrices)
        self.weights = FFDWeights(lattice, self.matrices[:, :3, 3], derivatives=True)
        self.outside_distance = lattice.outside_distance(self.matrices[:, :3, 3])

    def warp(self, lattice: Lattice) -> WarpedMatrices:
        n = len(self.matrices)
        positions, linear = np.empty((3, n)), np.empty((9, n))
        folded = np.empty(n, dtype=bool)
        # Chunk by chunk: each chunk's Jacobians are orthogonalized while they
        # are still in the cache.
        for part, moved, jacobians in self.weights.chunks(lattice, jacobian=True):
            positions[:, part] = moved
            linear[:, part], folded[part] = _warped_linear(
                self._linear[:, part], jacobians, self.keep_axis
            )
        return WarpedMatrices(
            _assemble(self.matrices, positions, linear), folded, self.outside_distance
        )
