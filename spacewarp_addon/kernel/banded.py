"""Block-tridiagonal linear systems, solved by block cyclic reduction.

The normal equations of a spline fit are block tridiagonal: each knot's
unknowns (its slope, or its value and slope) touch only the spans on either side
of it, so they meet only the neighbouring knots' unknowns. Cyclic reduction
eliminates every other block at once, about log2(N) vectorized rounds instead of
a loop over the N blocks (Thomas) or a dense O(N^3) solve; for a symmetric
positive definite system it is Gaussian elimination in another order, stable
without pivoting.

Shapes: N blocks of size b, M right-hand sides. ``diagonal`` (N, b, b) holds
the blocks A[i, i], ``lower`` (N - 1, b, b) the blocks A[i + 1, i]; the upper
blocks A[i, i + 1] are ``lower[i]`` transposed (the system is symmetric).
"""

from __future__ import annotations

import numpy as np


def _transpose(blocks: np.ndarray) -> np.ndarray:
    return np.swapaxes(blocks, -1, -2)


def _solve_blocks(blocks: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """(n, b, c) solutions of (n, b, b) ``blocks`` against (n, b, c) ``rhs``."""
    if blocks.shape[-1] == 1:
        return rhs / blocks
    if blocks.shape[-1] == 2:
        # Closed form (the blocks are positive definite: Schur complements of
        # a positive definite system); np.linalg.solve's per-call cost is most
        # of the time on small batches.
        a, b = blocks[:, 0, 0, None], blocks[:, 0, 1, None]
        c, d = blocks[:, 1, 0, None], blocks[:, 1, 1, None]
        det = a * d - b * c
        top, bottom = rhs[:, 0], rhs[:, 1]
        return np.stack([(d * top - b * bottom) / det, (a * bottom - c * top) / det], axis=1)
    return np.linalg.solve(blocks, rhs)


def _reduce(sub: np.ndarray, diag: np.ndarray, sup: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solution (n, b, m) of the block rows ``sub[i] x[i-1] + diag[i] x[i] +
    sup[i] x[i+1] = rhs[i]``, each (n, b, b) (``sub[0]`` and ``sup[-1]`` zero)."""
    n = len(diag)
    if n == 1:
        return _solve_blocks(diag, rhs)
    b, m = diag.shape[-1], rhs.shape[-1]
    # Odd rows in terms of their even neighbours: x[j] = rho - alpha x[j-1] - gamma x[j+1].
    odd = slice(1, None, 2)
    solved = _solve_blocks(diag[odd], np.concatenate([sub[odd], sup[odd], rhs[odd]], axis=-1))
    alpha, gamma, rho = solved[..., :b], solved[..., b : 2 * b], solved[..., 2 * b :]
    evens = (n + 1) // 2
    zero = np.zeros((1, b, b))

    def around(values: np.ndarray, width: int):
        # Per even row i = 2k: the odd row before it (k - 1) and after it (k), zero-padded.
        padded = np.concatenate([np.zeros((1, b, width)), values, np.zeros((1, b, width))])
        before, after = padded[:evens], padded[1 : evens + 1]
        return before, after

    alpha_before, alpha_after = around(alpha, b)
    gamma_before, gamma_after = around(gamma, b)
    rho_before, rho_after = around(rho, m)
    e_sub, e_diag, e_sup, e_rhs = sub[0::2], diag[0::2], sup[0::2], rhs[0::2]
    new_diag = e_diag - e_sub @ gamma_before - e_sup @ alpha_after
    new_sub = -e_sub @ alpha_before
    new_sup = -e_sup @ gamma_after
    new_rhs = e_rhs - e_sub @ rho_before - e_sup @ rho_after
    new_sub[0] = zero[0]
    new_sup[-1] = zero[0]
    x_even = _reduce(new_sub, new_diag, new_sup, new_rhs)
    # Back to the odd rows: their neighbours are even rows (zero past the end).
    padded = np.concatenate([x_even, np.zeros((1, b, m))])
    count = n // 2
    x_odd = rho - alpha @ padded[:count] - gamma @ padded[1 : count + 1]
    x = np.empty((n, b, m))
    x[0::2], x[1::2] = x_even, x_odd
    return x


def solve_block_tridiagonal(diagonal: np.ndarray, lower: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solution (N, b, M) of the symmetric block-tridiagonal system with
    ``diagonal`` (N, b, b), ``lower`` (N - 1, b, b) and ``rhs`` (N, b, M)."""
    diagonal = np.asarray(diagonal, float)
    rhs = np.asarray(rhs, float)
    b = diagonal.shape[-1]
    lower = np.asarray(lower, float).reshape(-1, b, b)
    zero = np.zeros((1, b, b))
    sub = np.concatenate([zero, lower])
    sup = np.concatenate([_transpose(lower), zero])
    return _reduce(sub, diagonal, sup, rhs)


def solve_cyclic_block_tridiagonal(
    diagonal: np.ndarray, lower: np.ndarray, corner: np.ndarray, rhs: np.ndarray
) -> np.ndarray:
    """As ``solve_block_tridiagonal`` with one more pair of blocks: A[N-1, 0] =
    ``corner`` (b, b) (and A[0, N-1] its transpose), a periodic chain. Block 0 is
    solved last, by its Schur complement over the chain of blocks 1..N-1 (a
    principal block of a positive definite system, so positive definite too)."""
    diagonal = np.asarray(diagonal, float)
    lower = np.asarray(lower, float)
    corner = np.asarray(corner, float)
    rhs = np.asarray(rhs, float)
    n, b = diagonal.shape[:2]
    if n == 1:
        whole = diagonal[:1] + corner + corner.T
        return _solve_blocks(whole, rhs)
    # Chain blocks 1..N-1 and how they meet block 0: A[1, 0] and A[N-1, 0].
    coupling = np.zeros((n - 1, b, b))
    coupling[0] += lower[0]
    coupling[-1] += corner
    chain = solve_block_tridiagonal(
        diagonal[1:], lower[1:], np.concatenate([rhs[1:], coupling], axis=-1)
    )
    m = rhs.shape[-1]
    y, z = chain[..., :m], chain[..., m:]
    coupling_t = _transpose(coupling)
    schur = diagonal[0] - np.einsum("nij,njk->ik", coupling_t, z)
    x0 = np.linalg.solve(schur, rhs[0] - np.einsum("nij,njk->ik", coupling_t, y))
    x = np.empty((n, b, m))
    x[0] = x0
    x[1:] = y - z @ x0
    return x
