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

#: A Newton step that changes a matrix by less than this ends its iteration:
#: the step's size is the error it started from, and Newton's convergence is
#: quadratic, so the result is exact to round-off (about the step squared).
_NEWTON_LAST_STEP = 1e-9
_NEWTON_MAX_ITERATIONS = 12
_CHUNK = 8192


def to_soa(matrices: np.ndarray) -> np.ndarray:
    """(N, 3, 3) to (9, N)."""
    return np.ascontiguousarray(np.asarray(matrices, dtype=float).reshape(-1, 9).T)


def from_soa(soa: np.ndarray) -> np.ndarray:
    """(9, N) to (N, 3, 3)."""
    return np.ascontiguousarray(soa.T).reshape(-1, 3, 3)


def affine_inverse(matrices: np.ndarray) -> np.ndarray:
    """Inverses (..., 4, 4) of affine matrices (..., 4, 4), last row 0, 0, 0, 1,
    through the 3x3 adjugate: a closed form over the entries laid out as rows
    (9 and 3, N), much faster than LAPACK on stacks of small matrices."""
    m = np.asarray(matrices, dtype=float)
    if m.size <= 16 * 4:
        # A few matrices: LAPACK is quicker, while its threads are idle; above
        # this the closed form wins, and it stays as quick on a busy machine.
        return np.linalg.inv(m)
    flat = m.reshape(-1, 16)
    a00, a01, a02, t0, a10, a11, a12, t1, a20, a21, a22, t2 = flat[:, :12].T.copy()
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    r = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    out = np.zeros_like(flat)
    rows = (
        (c00 * r, (a02 * a21 - a01 * a22) * r, (a01 * a12 - a02 * a11) * r),
        (c01 * r, (a00 * a22 - a02 * a20) * r, (a02 * a10 - a00 * a12) * r),
        (c02 * r, (a01 * a20 - a00 * a21) * r, (a00 * a11 - a01 * a10) * r),
    )
    for i, (x, y, z) in enumerate(rows):
        out[:, 4 * i], out[:, 4 * i + 1], out[:, 4 * i + 2] = x, y, z
        out[:, 4 * i + 3] = -(x * t0 + y * t1 + z * t2)
    out[:, 15] = 1.0
    return out.reshape(m.shape)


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


#: The entries (a, b, c, d) of cof(X)[k] = X[a] X[b] - X[c] X[d] (flat
#: row-major indices, ``_COF`` by rows): products of rows, no gathered copies.
_COF_ROWS = tuple(tuple(int(i) for i in column) for column in _COF.T)


def _newton_polar(x: np.ndarray):
    """Scaled Newton iteration X <- (g X + X^-T / g) / 2 on (9, n) matrices with
    det > 0; returns the rotations and a mask of those that converged. The
    cofactors are products of whole rows into reused buffers (a gather of
    rows would copy them four times per step)."""
    x = x.copy()
    nxt, cof = np.empty_like(x), np.empty_like(x)
    product = np.empty(x.shape[1])
    converged = np.zeros(x.shape[1], dtype=bool)
    for _ in range(_NEWTON_MAX_ITERATIONS):
        for k, (a, b, c, d) in enumerate(_COF_ROWS):
            np.multiply(x[a], x[b], out=cof[k])
            np.multiply(x[c], x[d], out=product)
            cof[k] -= product
        det = np.einsum("ij,ij->j", x[:3], cof[:3])
        nx = np.einsum("ij,ij->j", x, x)
        nc = np.einsum("ij,ij->j", cof, cof)
        gamma = (nc / (det * det * nx)) ** 0.25
        np.multiply(x, 0.5 * gamma, out=nxt)
        cof *= 0.5 / (gamma * det)
        nxt += cof
        np.subtract(nxt, x, out=cof)
        np.abs(cof, out=cof)
        change = cof.max(axis=0)
        x, nxt = nxt, x
        converged = change < _NEWTON_LAST_STEP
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


def polar_rotation_soa(soa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def polar_rotation(matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest proper rotations (N, 3, 3) of (N, 3, 3) matrices, and a (N,) fold mask."""
    m = np.asarray(matrices, dtype=float)
    if m.ndim != 3 or m.shape[1:] != (3, 3):
        raise ValueError(f"matrices must be (N, 3, 3), got {m.shape}")
    rotations, folded = polar_rotation_soa(to_soa(m))
    return from_soa(rotations), folded


def gram_schmidt_rotation(axes: np.ndarray, keep_axis: int) -> np.ndarray:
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


# -- rotation representations ----------------------------------------------------------
#
# Blender's conventions: quaternions are (w, x, y, z); an Euler triple is indexed by
# axis (X, Y, Z angle) whatever the order, and order "XYZ" means X is applied first:
# R = Rz @ Ry @ Rx for column vectors. Axis-angle is (angle, x, y, z).

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_TWO_PI = 2.0 * np.pi


def axis_rotations(axis: int, angles: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) by ``angles`` (N,) radians about one coordinate axis."""
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros((len(angles), 3, 3))
    j, k = (axis + 1) % 3, (axis + 2) % 3
    out[:, axis, axis] = 1.0
    out[:, j, j] = c
    out[:, j, k] = -s
    out[:, k, j] = s
    out[:, k, k] = c
    return out


def euler_to_matrix(euler: np.ndarray, order: str) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of Euler angles (N, 3) in Blender's ``order``."""
    e = np.asarray(euler, dtype=float)
    axes = ["XYZ".index(a) for a in order]
    out = axis_rotations(axes[0], e[:, axes[0]])
    for axis in axes[1:]:
        out = axis_rotations(axis, e[:, axis]) @ out
    return out


# Blender's RotOrderInfo: axis permutation and parity per order.
_EULER_AXES = {
    "XYZ": ((0, 1, 2), False),
    "XZY": ((0, 2, 1), True),
    "YXZ": ((1, 0, 2), True),
    "YZX": ((1, 2, 0), False),
    "ZXY": ((2, 0, 1), False),
    "ZYX": ((2, 1, 0), True),
}


def matrix_to_euler_pair(rotations: np.ndarray, order: str) -> tuple[np.ndarray, np.ndarray]:
    """The two Euler solutions (N, 3) each of rotation matrices (N, 3, 3), as in
    Blender's ``mat3_normalized_to_eulo2``."""
    if order not in _EULER_AXES:
        raise ValueError(f"order must be one of {EULER_ORDERS}, got {order!r}")
    (i, j, k), parity = _EULER_AXES[order]
    # Blender indexes mat[column][row]; m(c, r) below is that element.
    m = np.asarray(rotations, dtype=float)

    def el(col: int, row: int):
        return m[:, row, col]

    cy = np.hypot(el(i, i), el(i, j))
    regular = cy > 16.0 * np.finfo(np.float32).eps
    first = np.empty((len(m), 3))
    second = np.empty((len(m), 3))
    first[:, i] = np.where(regular, np.arctan2(el(j, k), el(k, k)), np.arctan2(-el(k, j), el(j, j)))
    first[:, j] = np.arctan2(-el(i, k), cy)
    first[:, k] = np.where(regular, np.arctan2(el(i, j), el(i, i)), 0.0)
    second[:, i] = np.where(regular, np.arctan2(-el(j, k), -el(k, k)), first[:, i])
    second[:, j] = np.where(regular, np.arctan2(-el(i, k), -cy), first[:, j])
    second[:, k] = np.where(regular, np.arctan2(-el(i, j), -el(i, i)), first[:, k])
    if parity:
        first, second = -first, -second
    return first, second


def _wrap_near(angles: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``angles`` shifted by whole turns to lie within half a turn of ``reference``."""
    return angles + _TWO_PI * np.round((reference - angles) / _TWO_PI)


def matrix_to_euler(
    rotations: np.ndarray, order: str, reference: np.ndarray | None = None
) -> np.ndarray:
    """Euler angles (N, 3) of rotation matrices (N, 3, 3) in ``order``.

    With ``reference`` (N, 3), each result is the solution (of the two, plus
    whole turns per angle) nearest to its reference, so a sequence stays
    continuous and on the animator's own branch of +-360 degrees.
    """
    first, second = matrix_to_euler_pair(rotations, order)
    if reference is None:
        return first
    ref = np.asarray(reference, dtype=float)
    first = _wrap_near(first, ref)
    second = _wrap_near(second, ref)
    pick_second = np.abs(second - ref).sum(1) < np.abs(first - ref).sum(1)
    return np.where(pick_second[:, None], second, first)


def euler_sequence(
    rotations: np.ndarray, order: str, start_reference: np.ndarray | None
) -> np.ndarray:
    """Continuous Euler angles (F, C, 3) of rotations (F, C, 3, 3) over F frames.

    ``start_reference`` (C, 3) places frame 0, and each later frame is nearest
    the one before, so no angle flips or jumps by a whole turn. A reference per
    frame (F, C, 3), such as the animator's own curves, is used first, all frames
    at once; where the result then jumps between frames anywhere, that control is
    done frame after frame from its first reference instead.
    """
    rot = np.asarray(rotations, dtype=float)
    reference = np.asarray(start_reference, dtype=float)
    f, c = rot.shape[:2]
    if reference.ndim == 3:
        fast = matrix_to_euler(rot.reshape(-1, 3, 3), order, reference.reshape(-1, 3)).reshape(
            f, c, 3
        )
        jumps = np.abs(np.diff(fast, axis=0)).max(axis=(0, 2)) if f > 1 else np.zeros(c)
        slow = np.flatnonzero(jumps > np.radians(90.0))
        if len(slow):
            fast[:, slow] = euler_sequence(rot[:, slow], order, reference[0, slow])
        return fast
    return _continuous_euler(rot, order, reference)


def _wrapped(delta: np.ndarray) -> np.ndarray:
    """Angle differences brought within half a turn (whole turns removed)."""
    return delta - _TWO_PI * np.round(delta / _TWO_PI)


def _continuous_euler(rot: np.ndarray, order: str, start: np.ndarray) -> np.ndarray:
    """Euler angles (F, C, 3) of rotations (F, C, 3, 3), each frame the solution
    (of the two, plus whole turns) nearest the frame before, frame 0 nearest
    ``start`` (C, 3). Which of the two solutions a frame takes depends only on
    which the frame before took (the whole turns cancel), so the choices are
    made over the frames with two states per control and the turns added by a
    cumulative sum."""
    f, c = rot.shape[:2]
    first, second = matrix_to_euler_pair(rot.reshape(-1, 3, 3), order)
    candidates = np.stack([first.reshape(f, c, 3), second.reshape(f, c, 3)], axis=2)
    controls = np.arange(c)
    # Frame 0: the solution nearest the start (as matrix_to_euler picks it).
    near = candidates[0] + _TWO_PI * np.round((start[:, None] - candidates[0]) / _TWO_PI)
    distance = np.abs(near - start[:, None]).sum(axis=2)
    state = np.empty((f, c), dtype=int)
    state[0] = (distance[:, 1] < distance[:, 0]).astype(int)
    if f > 1:
        # (F-1, C, previous state, next state) distance between the solutions.
        step = np.abs(_wrapped(candidates[1:, :, None] - candidates[:-1, :, :, None])).sum(axis=4)
        following = (step[..., 1] < step[..., 0]).astype(int)  # (F-1, C, previous state)
        if (following == [0, 1]).all():  # no control ever changes solution
            state[1:] = state[0]
        else:
            for frame in range(1, f):
                state[frame] = following[frame - 1, controls, state[frame - 1]]
    chosen = candidates[np.arange(f)[:, None], controls[None, :], state]  # (F, C, 3)
    out = np.empty((f, c, 3))
    out[0] = near[controls, state[0]]
    out[1:] = out[0] + np.cumsum(_wrapped(np.diff(chosen, axis=0)), axis=0)
    return out


def _quaternion_maps():
    """Constant maps of the two conversions below (both linear in what they read).

    ``to_k`` (9, 16) and ``k_offset`` (16,) give, from a rotation's entries, the
    symmetric 4 x 4 matrix K with K[a, b] = 4 q_a q_b (w, x, y, z) of its unit
    quaternion q; ``from_outer`` (16, 9) gives the matrix's entries from the outer
    product q q^T of a unit quaternion (each entry is a combination of them).
    """
    to_k = np.zeros((3, 3, 4, 4))
    diagonal = [(1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)]
    for a, signs in enumerate(diagonal):  # 1 + trace, 1 + 2 m00 - trace, ...
        for axis, sign in enumerate(signs):
            to_k[axis, axis, a, a] = sign
    # Off the diagonal: differences (with w) and sums (between x, y, z) of m[r, c].
    for a, b, r, c, sign in [
        (0, 1, 2, 1, -1), (0, 2, 0, 2, -1), (0, 3, 1, 0, -1),
        (1, 2, 0, 1, 1), (1, 3, 0, 2, 1), (2, 3, 1, 2, 1),
    ]:  # fmt: skip
        to_k[r, c, a, b] = to_k[r, c, b, a] = 1.0
        to_k[c, r, a, b] = to_k[c, r, b, a] = float(sign)
    from_outer = np.zeros((4, 4, 3, 3))
    w, x, y, z = range(4)
    for axis, (p, q, o) in enumerate([(x, y, z), (y, z, x), (z, x, y)]):
        # Diagonal: w^2 + p^2 - q^2 - o^2 along p's own axis.
        from_outer[w, w, axis, axis] = from_outer[p, p, axis, axis] = 1.0
        from_outer[q, q, axis, axis] = from_outer[o, o, axis, axis] = -1.0
        # 2 (p q -+ w o) at (p, q) and (q, p), counted on both halves of q q^T.
        i, j = axis, (axis + 1) % 3
        for u, v in ((p, q), (q, p)):
            from_outer[u, v, i, j] += 1.0
            from_outer[u, v, j, i] += 1.0
        for u, v in ((w, o), (o, w)):
            from_outer[u, v, i, j] -= 1.0
            from_outer[u, v, j, i] += 1.0
    # The constant 1 of each diagonal entry.
    return to_k.reshape(9, 16), np.eye(4).reshape(16), from_outer.reshape(16, 9)


_TO_K, _K_OFFSET, _FROM_OUTER = _quaternion_maps()


def matrix_to_quaternion(rotations: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) (w, x, y, z) of rotation matrices (N, 3, 3).

    Shepperd's method: the row of K = 4 q q^T at its largest diagonal entry
    (4 q_a^2 for the largest component a, which comes out positive) divided by
    2 |q_a|, so no component is found by dividing by a small one."""
    m = np.asarray(rotations, dtype=float)
    n = len(m)
    k = (m.reshape(n, 9) @ _TO_K + _K_OFFSET).reshape(n, 4, 4)
    diagonal = np.einsum("nii->ni", k)
    best = np.argmax(diagonal, axis=1)
    rows = np.arange(n)
    q = k[rows, best] / np.sqrt(np.maximum(diagonal[rows, best], 1e-300))[:, None]
    return q / np.linalg.norm(q, axis=1)[:, None]


def quaternion_to_matrix(quaternions: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of quaternions (N, 4) (w, x, y, z), normalized first
    (Blender normalizes stored quaternions before use)."""
    q = np.asarray(quaternions, dtype=float)
    n = len(q)
    outer = (q[:, :, None] * q[:, None, :]).reshape(n, 16)
    squared = outer[:, ::5].sum(axis=1)  # |q|^2: the diagonal of q q^T
    return ((outer @ _FROM_OUTER) / squared[:, None]).reshape(n, 3, 3)


def quaternion_sequence(rotations: np.ndarray, start_reference: np.ndarray | None) -> np.ndarray:
    """Quaternions (F, C, 4) of rotations (F, C, 3, 3), each frame in the hemisphere
    of the one before (frame 0 in that of ``start_reference`` (C, 4))."""
    rot = np.asarray(rotations, dtype=float)
    f, c = rot.shape[:2]
    q = matrix_to_quaternion(rot.reshape(-1, 3, 3)).reshape(f, c, 4)
    # A frame flips when it points away from the previous one; the sign each
    # frame needs is the running product of those flips.
    previous = np.concatenate([np.asarray(start_reference, dtype=float)[None], q[:-1]])
    step = np.where(np.einsum("fci,fci->fc", q, previous) < 0, -1.0, 1.0)
    return q * np.cumprod(step, axis=0)[..., None]


def axis_angle_to_matrix(axis_angles: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of Blender axis-angles (N, 4) (angle, x, y, z)."""
    aa = np.asarray(axis_angles, dtype=float)
    axis = aa[:, 1:]
    norm = np.linalg.norm(axis, axis=1)
    # Blender treats a zero axis as no rotation.
    unit = np.where(norm[:, None] > 0, axis / np.where(norm > 0, norm, 1.0)[:, None], 0.0)
    half = np.where(norm > 0, aa[:, 0], 0.0) / 2.0
    q = np.column_stack([np.cos(half), unit * np.sin(half)[:, None]])
    return quaternion_to_matrix(q)


def axis_angle_sequence(rotations: np.ndarray, start_reference: np.ndarray | None) -> np.ndarray:
    """Axis-angles (F, C, 4) (angle, x, y, z) of rotations (F, C, 3, 3), continuous:
    the axis kept on the side of the previous frame's axis, the angle within half
    a turn of the previous angle (frame 0 against ``start_reference`` (C, 4))."""
    rot = np.asarray(rotations, dtype=float)
    f, c = rot.shape[:2]
    q = matrix_to_quaternion(rot.reshape(-1, 3, 3)).reshape(f, c, 4)
    out = np.empty((f, c, 4))
    previous = np.asarray(start_reference, dtype=float).copy()
    for frame in range(f):
        w = np.clip(q[frame, :, 0], -1.0, 1.0)
        vector = q[frame, :, 1:]
        sin_half = np.linalg.norm(vector, axis=1)
        angle = 2.0 * np.arctan2(sin_half, w)
        ref_axis = previous[:, 1:]
        ref_norm = np.linalg.norm(ref_axis, axis=1)
        fallback = np.where(
            ref_norm[:, None] > 0,
            ref_axis / np.where(ref_norm > 0, ref_norm, 1.0)[:, None],
            np.array([0.0, 1.0, 0.0]),
        )
        # No rotation: any axis will do, keep the previous one.
        axis = np.where(
            sin_half[:, None] > 1e-12,
            vector / np.where(sin_half > 1e-12, sin_half, 1.0)[:, None],
            fallback,
        )
        flip = np.einsum("ci,ci->c", axis, fallback) < 0
        axis[flip] *= -1.0
        angle[flip] *= -1.0
        angle = _wrap_near(angle, previous[:, 0])
        out[frame, :, 0] = angle
        out[frame, :, 1:] = axis
        previous = out[frame]
    return out


def rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees between the orientations of matrices ``a`` and ``b``
    (..., 3, 3) or (..., 4, 4); scale in their columns is divided out first."""

    def unit(m: np.ndarray):
        r = np.asarray(m, dtype=float)[..., :3, :3]
        return r / np.linalg.norm(r, axis=-2)[..., None, :]

    relative = np.swapaxes(unit(a), -1, -2) @ unit(b)
    cos = (np.trace(relative, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
