"""FFD evaluation: deformed positions and analytic Jacobians, all points at once.

The displacement field of a lattice is a tensor product of per-axis bases:
``d(x) = sum_ijk Bu_i(u) Bv_j(v) Bw_k(w) D_ijk`` with D the control points'
world offsets from the rest grid. Working in displacement form makes the rest
lattice exactly the identity. For a set of query points the trivariate weights
form a (l*m*n, N) matrix W, so the displacements of every point are one matrix
product ``D^T @ W``; because the FFD is linear in its control points, W can be
computed once for samples that do not move (``FFDWeights``) and every later
lattice edit is that one product.
"""

from __future__ import annotations

import numpy as np

from .basis import axis_basis
from .lattice import Lattice, _as_points

#: Points per chunk: keeps the (l*m*n, chunk) weight blocks near the cache.
CHUNK = 8192


def _trivariate_weights(lattice: Lattice, points: np.ndarray, derivatives: bool):
    """Weights (l*m*n, k, N) of the displacement field at world points (N, 3).

    Slot 0 holds the weights of the displacement; with ``derivatives`` slots
    1..3 hold their derivatives with respect to the index-space parameters
    u, v, w (k = 4), so one matrix product gives values and Jacobians.
    Fading outside the box (``FALLOFF``) is folded into the weights.
    """
    u = lattice.parameters(points)
    counts = lattice.resolution
    width = lattice.falloff * (np.array(counts) - 1.0)
    axes = [
        axis_basis(u[:, a], counts[a], lattice.interpolation[a], lattice.outside, width[a])
        for a in range(3)
    ]
    (bu, du, fu, dfu), (bv, dv, fv, dfv), (bw, dw, fw, dfw) = axes
    n = len(u)
    l, m, k = counts
    slots = 4 if derivatives else 1
    weights = np.empty((l * m * k, slots, n))

    def outer(a, b, c, out):
        ab = (a[:, None, :] * b[None, :, :]).reshape(-1, n)
        np.multiply(ab[:, None, :], c[None, :, :], out=out.reshape(-1, c.shape[0], n))
        return ab

    buv = outer(bu, bv, bw, weights[:, 0])
    if derivatives:
        outer(du, bv, bw, weights[:, 1])
        outer(bu, dv, bw, weights[:, 2])
        np.multiply(buv[:, None, :], dw[None, :, :], out=weights[:, 3].reshape(-1, k, n))
    if fu is not None:
        fade = fu * fv * fw
        if derivatives:
            weights[:, 1] *= fade
            weights[:, 1] += weights[:, 0] * (dfu * fv * fw)
            weights[:, 2] *= fade
            weights[:, 2] += weights[:, 0] * (fu * dfv * fw)
            weights[:, 3] *= fade
            weights[:, 3] += weights[:, 0] * (fu * fv * dfw)
        weights[:, 0] *= fade
    return weights


def _apply_weights(lattice: Lattice, weights: np.ndarray):
    """Displacements (3, N) and, with derivative slots, Jacobians as (9, N)
    (row-major 3x3 per point: d position_c / d x_k), world space."""
    offsets = lattice.displacements.reshape(-1, 3).T  # (3, l*m*n)
    slots, n = weights.shape[1], weights.shape[2]
    field = (offsets @ weights.reshape(weights.shape[0], -1)).reshape(3, slots, n)
    displacement = field[:, 0]
    if slots == 1:
        return displacement, None
    gradient = lattice.parameter_gradient  # (3 parameters, 3 world axes)
    jacobian = np.empty((3, 3, n))
    for c in range(3):
        np.matmul(gradient.T, field[c, 1:], out=jacobian[c])
        jacobian[c, c] += 1.0
    return displacement, jacobian.reshape(9, n)


def evaluate(lattice: Lattice, points, jacobian: bool = False):
    """Deformed world positions (N, 3) of world points (N, 3), and with
    ``jacobian`` the (N, 3, 3) world-space Jacobians d x' / d x."""
    pts = _as_points(points)
    n = len(pts)
    moved = np.empty((n, 3))
    jac = np.empty((n, 9)) if jacobian else None
    for s in range(0, n, CHUNK):
        chunk = pts[s : s + CHUNK]
        d, j = _apply_weights(lattice, _trivariate_weights(lattice, chunk, jacobian))
        moved[s : s + CHUNK] = chunk + d.T
        if jacobian:
            jac[s : s + CHUNK] = j.T
    return (moved, jac.reshape(n, 3, 3)) if jacobian else moved


def deform(lattice: Lattice, points) -> np.ndarray:
    """Deformed world positions (N, 3) of world points (N, 3)."""
    return evaluate(lattice, points)


def jacobian(lattice: Lattice, points) -> np.ndarray:
    """Analytic world-space Jacobians (N, 3, 3) of the deformation at world points (N, 3)."""
    return evaluate(lattice, points, jacobian=True)[1]


def _rest_signature(lattice: Lattice):
    return (
        lattice.resolution,
        lattice.interpolation,
        lattice.outside,
        lattice.falloff,
        lattice.matrix_world.tobytes(),
        lattice.grid_start.tobytes(),
        lattice.grid_step.tobytes(),
    )


class FFDWeights:
    """Precomputed weights of a fixed set of world points (N, 3) under one rest lattice.

    Valid for every lattice with the same rest grid, matrix, resolution and
    interpolation; only the control points may differ. ``deform`` and
    ``deform_with_jacobian`` are then one matrix product each. Memory: 8 bytes
    times l*m*n times N (four times that with derivatives).
    """

    def __init__(self, lattice: Lattice, points, derivatives: bool = False):
        self.points = _as_points(points).copy()
        self.derivatives = derivatives
        self._signature = _rest_signature(lattice)
        n = len(self.points)
        slots = 4 if derivatives else 1
        self.weights = np.empty((int(np.prod(lattice.resolution)), slots, n))
        for s in range(0, n, CHUNK):
            self.weights[:, :, s : s + CHUNK] = _trivariate_weights(
                lattice, self.points[s : s + CHUNK], derivatives
            )

    def check(self, lattice: Lattice) -> None:
        """Raise ValueError when ``lattice`` does not share the weights' rest lattice."""
        if _rest_signature(lattice) != self._signature:
            raise ValueError(
                "these FFD weights were computed for another rest lattice "
                "(matrix, grid, resolution or interpolation differ): compute them again"
            )

    def deform(self, lattice: Lattice) -> np.ndarray:
        """Deformed world positions (N, 3) of the prepared points."""
        self.check(lattice)
        offsets = lattice.displacements.reshape(-1, 3).T
        return self.points + (offsets @ self.weights[:, 0]).T

    def deform_with_jacobian(self, lattice: Lattice):
        """Deformed positions (N, 3) and Jacobians as (9, N), world space."""
        if not self.derivatives:
            raise ValueError("these FFD weights hold no derivatives (derivatives=False)")
        self.check(lattice)
        d, j = _apply_weights(lattice, self.weights)
        return self.points + d.T, j
