"""Orthogonalizing deformed axes: the nearest rotation, or Gram-Schmidt from a kept axis.

Matrices are handled "structure of arrays" internally, as (9, N) with the
row-major entries of each 3x3 matrix along the first axis, because NumPy is far
faster on long contiguous rows than on stacks of small matrices.
"""

from __future__ import annotations

import numpy as np

# cof(X)[r, c] = X[r+1, c+1] X[r+2, c+2] - X[r+1, c+2] X[r+2, c+1], flat 3r + c.
_COF = np.array(
    [
        [3 * ((r + 1) % 3) + (c + 1) % 3 for r in range(3) for c in range(3)],
        [3 * ((r + 2) % 3) + (c + 2) % 3 for r in range(3) for c in range(3)],
        [3 * ((r + 1) % 3) + (c + 2) % 3 for r in range(3) for c in range(3)],
        [3 * ((r + 2) % 3) + (c + 1) % 3 for r in range(3) for c in range(3)],
    ]
)

#: det(M) / (|M|_F / sqrt 3)^3 at or below which a matrix counts as folded:
#: its orientation is then undefined or mirrored.
FOLD_TOLERANCE = 1e-6

_NEWTON_TOLERANCE = 1e-14
_NEWTON_MAX_ITERATIONS = 12
_CHUNK = 8192


def to_soa(matrices: np.ndarray) -> np.ndarray:
    """(N, 3, 3) to (9, N)."""
    return np.ascontiguousarray(np.asarray(matrices, dtype=float).reshape(-1, 9).T)


def from_soa(soa: np.ndarray) -> np.ndarray:
    """(9, N) to (N, 3, 3)."""
    return np.ascontiguousarray(soa.T).reshape(-1, 3, 3)


def matmul_soa(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Products a @ b of (9, N) matrices, as (9, N)."""
    a3 = a.reshape(3, 3, -1)
    b3 = b.reshape(3, 3, -1)
    out = np.empty((3, 3, a3.shape[2]))
    for r in range(3):
        np.multiply(a3[r, 0], b3[0], out=out[r])
        out[r] += a3[r, 1] * b3[1]
        out[r] += a3[r, 2] * b3[2]
    return out.reshape(9, -1)


def fold_measure(soa: np.ndarray) -> np.ndarray:
    """(N,) det(M) / (|M|_F / sqrt 3)^3: 1 for a rotation, <= 0 for a fold."""
    cof0 = soa[_COF[0, :3]] * soa[_COF[1, :3]] - soa[_COF[2, :3]] * soa[_COF[3, :3]]
    det = np.einsum("ij,ij->j", soa[:3], cof0)
    norm = np.einsum("ij,ij->j", soa, soa)
    with np.errstate(divide="ignore", invalid="ignore"):
        measure = det / (norm / 3.0) ** 1.5
    return np.where(norm > 0, measure, 0.0)


def _newton_polar(x: np.ndarray):
    """Scaled Newton iteration X <- (g X + X^-T / g) / 2 on (9, n) matrices with
    det > 0; returns the rotations and a mask of those that converged."""
    x = x.copy()
    converged = np.zeros(x.shape[1], dtype=bool)
    for _ in range(_NEWTON_MAX_ITERATIONS):
        cof = x[_COF[0]] * x[_COF[1]]
        cof -= x[_COF[2]] * x[_COF[3]]
        det = np.einsum("ij,ij->j", x[:3], cof[:3])
        nx = np.einsum("ij,ij->j", x, x)
        nc = np.einsum("ij,ij->j", cof, cof)
        gamma = (nc / (det * det * nx)) ** 0.25
        nxt = x * (0.5 * gamma)
        cof *= 0.5 / (gamma * det)
        nxt += cof
        change = np.abs(nxt - x).max(axis=0)
        x = nxt
        converged = change < _NEWTON_TOLERANCE * 8
        if converged.all():
            break
    return x, converged


def _svd_polar(matrices: np.ndarray) -> np.ndarray:
    """Nearest proper rotations (n, 3, 3) of any (n, 3, 3) matrices, folds included."""
    u, _, vt = np.linalg.svd(matrices)
    sign = np.sign(np.linalg.det(u @ vt))
    sign[sign == 0] = 1.0
    u[:, :, 2] *= sign[:, None]
    return u @ vt


def polar_rotation_soa(soa: np.ndarray):
    """Nearest proper rotation of each (9, N) matrix, and a (N,) fold mask.

    Regular matrices go through a scaled Newton iteration; folded ones (det
    near zero or negative), and any that fail to converge, through an SVD whose
    smallest singular direction is flipped so the result is never a reflection.
    """
    soa = np.asarray(soa, dtype=float)
    n = soa.shape[1]
    rotations = np.empty((9, n))
    folded = fold_measure(soa) <= FOLD_TOLERANCE
    fallback = folded.copy()
    for s in range(0, n, _CHUNK):
        chunk = slice(s, s + _CHUNK)
        regular = ~folded[chunk]
        block = soa[:, chunk]
        if regular.all():
            rot, ok = _newton_polar(block)
            rotations[:, chunk] = rot
        else:
            rot, ok_regular = _newton_polar(block[:, regular])
            rotations[:, np.arange(s, s + block.shape[1])[regular]] = rot
            ok = np.ones(block.shape[1], dtype=bool)
            ok[regular] = ok_regular
        fallback[chunk] |= ~ok
    if fallback.any():
        rotations[:, fallback] = to_soa(_svd_polar(from_soa(soa[:, fallback])))
    return rotations, folded


def polar_rotation(matrices) -> tuple[np.ndarray, np.ndarray]:
    """Nearest proper rotations (N, 3, 3) of (N, 3, 3) matrices, and a (N,) fold mask."""
    m = np.asarray(matrices, dtype=float)
    if m.ndim != 3 or m.shape[1:] != (3, 3):
        raise ValueError(f"matrices must be (N, 3, 3), got {m.shape}")
    rotations, folded = polar_rotation_soa(to_soa(m))
    return from_soa(rotations), folded


def gram_schmidt_rotation(axes, keep_axis: int) -> np.ndarray:
    """Rotations (N, 3, 3) from deformed axes (N, 3, 3) (columns are axes).

    Axis ``keep_axis`` (0 = X, 1 = Y, 2 = Z) keeps its deformed direction
    exactly; the next axis is made orthogonal to it and the third completes a
    right-handed frame. Where the first two axes are (nearly) parallel the
    nearest rotation is used instead.
    """
    a = np.asarray(axes, dtype=float)
    if a.ndim != 3 or a.shape[1:] != (3, 3):
        raise ValueError(f"axes must be (N, 3, 3), got {a.shape}")
    if keep_axis not in (0, 1, 2):
        raise ValueError(f"keep_axis must be 0, 1 or 2, got {keep_axis!r}")
    i, j, k = keep_axis, (keep_axis + 1) % 3, (keep_axis + 2) % 3
    first = a[:, :, i]
    second = a[:, :, j]
    first_len = np.linalg.norm(first, axis=1)
    e1 = first / np.where(first_len > 0, first_len, 1.0)[:, None]
    second = second - np.einsum("ni,ni->n", second, e1)[:, None] * e1
    second_len = np.linalg.norm(second, axis=1)
    e2 = second / np.where(second_len > 0, second_len, 1.0)[:, None]
    out = np.empty_like(a)
    out[:, :, i] = e1
    out[:, :, j] = e2
    out[:, :, k] = np.cross(e1, e2)
    scale = np.linalg.norm(a, axis=(1, 2)) / np.sqrt(3.0)
    bad = (first_len <= 1e-9 * scale) | (second_len <= 1e-9 * scale)
    if bad.any():
        out[bad] = _svd_polar(a[bad])
    return out
