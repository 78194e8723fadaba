"""Per-axis basis matrices of the lattice interpolations and their derivatives.

Everything here works on one lattice axis at a time, in *index units*: the
parameter ``u`` of a point is its position along the axis measured in grid
steps from the first lattice point, so the box spans ``0 <= u <= count - 1``.

Arrays are laid out "structure of arrays": a basis matrix has shape
``(count, N)``, one row per lattice point of the axis and one column per query
point. NumPy is several times faster on long trailing axes than on small ones,
and the trivariate weights are then outer products of rows.
"""

from __future__ import annotations

from math import comb

import numpy as np

#: Interpolations the kernel knows. ``BEZIER`` is Sederberg & Parry's Bernstein
#: basis over the whole axis; the other four are Blender's lattice types
#: (``KEY_LINEAR`` ...), evaluated exactly as Blender's Lattice modifier does.
INTERPOLATIONS = ("BEZIER", "LINEAR", "CARDINAL", "CATMULL_ROM", "BSPLINE")

#: How a point outside the rest box is treated.
#: ``CLAMP``: Blender's own behaviour for its types (taps clamped to the end
#: points), the parameter clamped to the box for Bezier. The displacement of
#: the nearest face carries on: outside points are translated, never rotated.
#: ``EXTEND``: the basis is continued linearly from the face (first order), so
#: the warp stays smooth in its first derivative across the faces.
#: ``FALLOFF``: the clamped warp fades smoothly to nothing over a border of
#: the lattice's ``falloff`` width, leaving far outside points unwarped.
OUTSIDE_MODES = ("CLAMP", "EXTEND", "FALLOFF")

# Blender's key_curve_position_weights as power-basis coefficients: the tap
# weights for taps i-1, i, i+1, i+2 are [1, t, t^2, t^3] @ C.
_CARDINAL_FC = {"CARDINAL": 0.71, "CATMULL_ROM": 0.5}


def _cardinal_coefficients(fc: float) -> np.ndarray:
    # Columns: taps; rows: powers 1, t, t^2, t^3.
    return np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-fc, 0.0, fc, 0.0],
            [2.0 * fc, fc - 3.0, 3.0 - 2.0 * fc, -fc],
            [-fc, 2.0 - fc, fc - 2.0, fc],
        ]
    )


_TAP_COEFFICIENTS = {
    "LINEAR": np.array([[0.0, 1.0, 0.0, 0.0], [0.0, -1.0, 1.0, 0.0], [0.0] * 4, [0.0] * 4]),
    "BSPLINE": np.array(
        [
            [1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0, 0.0],
            [-0.5, 0.0, 0.5, 0.0],
            [0.5, -1.0, 0.5, 0.0],
            [-1.0 / 6.0, 0.5, -0.5, 1.0 / 6.0],
        ]
    ),
    **{name: _cardinal_coefficients(fc) for name, fc in _CARDINAL_FC.items()},
}


def _derivative_coefficients(coefficients: np.ndarray) -> np.ndarray:
    """Coefficients of d/dt of a cubic power-basis table (rows 1, t, t^2, t^3)."""
    out = np.zeros_like(coefficients)
    out[0] = coefficients[1]
    out[1] = 2.0 * coefficients[2]
    out[2] = 3.0 * coefficients[3]
    return out


_TAP_DERIVATIVES = {k: _derivative_coefficients(v) for k, v in _TAP_COEFFICIENTS.items()}


def tap_weights(t: np.ndarray, interpolation: str) -> tuple[np.ndarray, np.ndarray]:
    """Blender's four tap weights and their t-derivatives, each (4, N), for t (N,)."""
    powers = np.empty((4, t.size))
    powers[0] = 1.0
    powers[1] = t
    np.multiply(t, t, out=powers[2])
    np.multiply(powers[2], t, out=powers[3])
    weights = _TAP_COEFFICIENTS[interpolation].T @ powers
    slopes = _TAP_DERIVATIVES[interpolation].T @ powers
    return weights, slopes


def bernstein_basis(s: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Bernstein polynomials of ``degree`` at s (N,) in [0, 1], and their s-derivatives.

    Returns two (degree + 1, N) arrays.
    """
    n = s.size
    one_minus = 1.0 - s
    s_pow = np.ones((degree + 1, n))
    r_pow = np.ones((degree + 1, n))
    for i in range(1, degree + 1):
        np.multiply(s_pow[i - 1], s, out=s_pow[i])
        np.multiply(r_pow[i - 1], one_minus, out=r_pow[i])
    binomials = np.array([comb(degree, i) for i in range(degree + 1)], dtype=float)
    basis = binomials[:, None] * s_pow * r_pow[::-1]
    # d/ds B_i^d = d (B_(i-1)^(d-1) - B_i^(d-1)).
    slopes = np.zeros((degree + 1, n))
    if degree > 0:
        lower = np.array([comb(degree - 1, i) for i in range(degree)], dtype=float)
        lower_basis = lower[:, None] * s_pow[:degree] * r_pow[degree - 1 :: -1]
        slopes[1:] += degree * lower_basis
        slopes[:-1] -= degree * lower_basis
    return basis, slopes


def _accumulate_taps(first_tap: np.ndarray, weights: np.ndarray, count: int) -> np.ndarray:
    """Sum tap weights (4, N) into a (count, N) basis, clamping tap indices like Blender."""
    n = first_tap.size
    basis = np.zeros((count, n))
    columns = np.arange(n)
    for a in range(4):
        rows = np.clip(first_tap + a, 0, count - 1)
        basis[rows, columns] += weights[a]
    return basis


def _blender_basis(u: np.ndarray, count: int, interpolation: str, inside_cell: bool):
    """Blender's clamped-tap basis at u (N,) in index units, and its u-derivative.

    With ``inside_cell`` the cell index is kept within the box, so that at the
    upper face the one-sided derivative is the one from inside the box.
    """
    cell = np.floor(u)
    if inside_cell:
        np.clip(cell, 0, count - 2, out=cell)
    t = u - cell
    weights, slopes = tap_weights(t, interpolation)
    first_tap = cell.astype(np.intp) - 1
    return (
        _accumulate_taps(first_tap, weights, count),
        _accumulate_taps(first_tap, slopes, count),
    )


def _clamped_basis(u: np.ndarray, count: int, interpolation: str):
    """Basis and u-derivative with u already clamped to the box [0, count - 1]."""
    if interpolation == "BEZIER":
        degree = count - 1
        basis, slopes = bernstein_basis(u / degree, degree)
        return basis, slopes / degree
    return _blender_basis(u, count, interpolation, inside_cell=True)


def _smoothstep_falloff(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1 at x <= 0 down to 0 at x >= 1 with zero slope at both ends, and its slope."""
    x = np.clip(x, 0.0, 1.0)
    value = 1.0 - x * x * (3.0 - 2.0 * x)
    slope = -6.0 * x * (1.0 - x)
    return value, slope


def axis_basis(
    u: np.ndarray,
    count: int,
    interpolation: str,
    outside: str = "CLAMP",
    falloff_width: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The basis of one lattice axis at parameters u (N,), in index units.

    Returns ``(basis, slopes, fade, fade_slopes)``: the (count, N) basis and its
    derivative with respect to u, and for ``FALLOFF`` the (N,) factor that fades
    the displacement outside the box and its derivative (None otherwise).
    ``falloff_width`` is the width of the fading border in index units.
    """
    u = np.asarray(u, dtype=float)
    last = count - 1
    if outside == "CLAMP":
        if interpolation == "BEZIER":
            clamped = np.clip(u, 0.0, last)
            basis, slopes = _clamped_basis(clamped, count, interpolation)
            slopes[:, clamped != u] = 0.0
            return basis, slopes, None, None
        # Blender's own deform: raw parameter, taps clamped.
        basis, slopes = _blender_basis(u, count, interpolation, inside_cell=False)
        return basis, slopes, None, None

    clamped = np.clip(u, 0.0, last)
    overshoot = u - clamped
    basis, slopes = _clamped_basis(clamped, count, interpolation)
    if outside == "EXTEND":
        basis += overshoot * slopes
        return basis, slopes, None, None
    if outside == "FALLOFF":
        outer = overshoot != 0.0
        slopes[:, outer] = 0.0
        fade, fade_slope = _smoothstep_falloff(np.abs(overshoot) / falloff_width)
        fade_slope *= np.sign(overshoot) / falloff_width
        return basis, slopes, fade, fade_slope
    raise ValueError(f"outside mode must be one of {OUTSIDE_MODES}, got {outside!r}")
