"""FFD evaluation: deformed positions and analytic Jacobians, all points at once.

The displacement field of a lattice is a tensor product of per-axis bases:
``d(x) = sum_ijk Bu_i(u) Bv_j(v) Bw_k(w) D_ijk`` with D the control points'
world offsets from the rest grid. Working in displacement form makes the rest
lattice exactly the identity.

Evaluation is factorized: with the pair weights ``Bv (x) Bw`` (m*n per point)
one matrix product contracts D over v and w for every point at once, leaving a
short sum over u. The derivatives along u, v and w reuse the same scheme with
the other two pairs. This touches 3 to 5 times less memory per point than
materializing all l*m*n trivariate weights, which is what bounds NumPy here.
Because the FFD is linear in its control points, the factors of samples that
do not move are computed once (``FFDWeights``) and every later lattice edit
costs only the products.

Internally points are (3, N) rows x, y, z ("structure of arrays"): NumPy is
several times faster on long rows than on many small vectors.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .basis import axis_basis
from .errors import RestLatticeChanged
from .lattice import Lattice, as_points

#: Points per chunk: big enough to amortize NumPy's per-call cost, small
#: enough that a chunk's intermediate products stay in the cache.
CHUNK = 8192


class Factors:
    """Per-axis bases of a set of N points and their pairwise products.

    Attributes:
        basis_u: (l, N) basis of the u axis (v and w live on in the pairs).
        slopes: three (count_a, N) derivatives with respect to u, v, w (index
            units), or None.
        pairs: (m*n, N) ``Bv (x) Bw``; with slopes also (l*n, N) ``Bu (x) Bw``
            and (l*m, N) ``Bu (x) Bv``.
        fade: (N,) factor of ``FALLOFF`` outside the box, or None.
        fade_slopes: (3, N) its derivatives along u, v, w, or None.
    """

    def __init__(self, lattice: Lattice, u: np.ndarray, derivatives: bool):
        counts = lattice.resolution
        width = lattice.falloff * (np.array(counts) - 1.0)
        axes = [
            axis_basis(
                u[a], counts[a], lattice.interpolation[a], lattice.outside, width[a], derivatives
            )
            for a in range(3)
        ]
        bu, bv, bw = (axis[0] for axis in axes)
        self.basis_u = bu
        self.slopes = tuple(axis[1] for axis in axes) if derivatives else None
        self.pairs = (_outer(bv, bw),) + ((_outer(bu, bw), _outer(bu, bv)) if derivatives else ())
        fades = [axis[2] for axis in axes]
        if fades[0] is None:
            self.fade = self.fade_slopes = None
        else:
            fu, fv, fw = fades
            dfu, dfv, dfw = (axis[3] for axis in axes)
            self.fade = fu * fv * fw
            self.fade_slopes = np.stack([dfu * fv * fw, fu * dfv * fw, fu * fv * dfw])

    @property
    def derivatives(self) -> bool:
        return self.slopes is not None

    @classmethod
    def chunked(cls, lattice: Lattice, xyz: np.ndarray, derivatives: bool) -> Factors:
        """The factors of world points (3, N), built a chunk at a time (the
        intermediate arrays of one chunk stay in the cache) and joined."""
        parts = [
            cls(lattice, lattice.parameters_soa(xyz[:, s : s + CHUNK]), derivatives)
            for s in range(0, xyz.shape[1], CHUNK)
        ]
        if len(parts) == 1:
            return parts[0]
        joined = object.__new__(cls)

        def join(name: str):
            first = getattr(parts[0], name)
            if first is None:
                return None
            if isinstance(first, tuple):
                return tuple(
                    np.concatenate([getattr(p, name)[i] for p in parts], axis=-1)
                    for i in range(len(first))
                )
            return np.concatenate([getattr(p, name) for p in parts], axis=-1)

        for name in ("basis_u", "slopes", "pairs", "fade", "fade_slopes"):
            setattr(joined, name, join(name))
        return joined

    def columns(self, part: slice, with_slopes: bool = True) -> Factors:
        """The factors of points ``part`` only (views, no copies)."""
        view = object.__new__(Factors)
        view.basis_u = self.basis_u[:, part]
        keep = with_slopes and self.slopes is not None
        view.slopes = tuple(s[:, part] for s in self.slopes) if keep else None
        view.pairs = tuple(p[:, part] for p in self.pairs)
        view.fade = None if self.fade is None else self.fade[part]
        view.fade_slopes = None if self.fade_slopes is None else self.fade_slopes[:, part]
        return view


def _outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise outer products (len(a) * len(b), N) of (len(a), N) and (len(b), N)."""
    return (a[:, None, :] * b[None, :, :]).reshape(-1, a.shape[1])


def _contract(basis: np.ndarray, partial: np.ndarray) -> np.ndarray:
    """sum_i basis[i] * partial[i] for basis (k, N) and partial (k * 3, N): (3, N)."""
    stacked = partial.reshape(len(basis), 3, -1)
    total = basis[0] * stacked[0]
    for i in range(1, len(basis)):
        total += basis[i] * stacked[i]
    return total


def offset_operands(lattice: Lattice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The control point offsets D (l, m, n, 3) arranged for the three contractions:
    (l*3, m*n), (m*3, l*n) and (n*3, l*m)."""
    d = lattice.displacements
    l, m, n = lattice.resolution
    return (
        np.ascontiguousarray(d.transpose(0, 3, 1, 2)).reshape(l * 3, m * n),
        np.ascontiguousarray(d.transpose(1, 3, 0, 2)).reshape(m * 3, l * n),
        np.ascontiguousarray(d.transpose(2, 3, 0, 1)).reshape(n * 3, l * m),
    )


def apply_factors(
    lattice: Lattice, operands: np.ndarray, factors: Factors
) -> tuple[np.ndarray, np.ndarray | None]:
    """Displacements (3, N) and, with slopes, world Jacobians as (9, N)
    (row-major 3x3 per point: d position_c / d x_k)."""
    bu = factors.basis_u
    over_vw = operands[0] @ factors.pairs[0]
    displacement = _contract(bu, over_vw)
    if not factors.derivatives:
        if factors.fade is not None:
            displacement *= factors.fade
        return displacement, None
    du, dv, dw = factors.slopes
    partials = np.empty((3, 3, bu.shape[1]))  # [parameter a, component c, point]
    partials[0] = _contract(du, over_vw)
    partials[1] = _contract(dv, operands[1] @ factors.pairs[1])
    partials[2] = _contract(dw, operands[2] @ factors.pairs[2])
    if factors.fade is not None:
        partials *= factors.fade
        partials += displacement[None] * factors.fade_slopes[:, None, :]
        displacement *= factors.fade
    # d position_c / d x_k = delta_ck + sum_a (d disp_c / d u_a) (d u_a / d x_k)
    gradient = lattice.parameter_gradient  # (3 parameters, 3 world axes)
    jacobian = np.empty((3, 3, bu.shape[1]))
    for c in range(3):
        np.matmul(gradient.T, partials[:, c], out=jacobian[c])
        jacobian[c, c] += 1.0
    return displacement, jacobian.reshape(9, -1)


def evaluate_soa(
    lattice: Lattice, xyz: np.ndarray, jacobian: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Deformed positions (3, N) of world points (3, N), and with ``jacobian``
    the world-space Jacobians d x' / d x as (9, N), row-major per point."""
    n = xyz.shape[1]
    moved = np.empty((3, n))
    jac = np.empty((9, n)) if jacobian else None
    operands = offset_operands(lattice)
    for s in range(0, n, CHUNK):
        chunk = xyz[:, s : s + CHUNK]
        factors = Factors(lattice, lattice.parameters_soa(chunk), jacobian)
        d, j = apply_factors(lattice, operands, factors)
        np.add(chunk, d, out=moved[:, s : s + CHUNK])
        if jacobian:
            jac[:, s : s + CHUNK] = j
    return moved, jac


def evaluate(
    lattice: Lattice, points: np.ndarray, jacobian: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Deformed world positions (N, 3) of world points (N, 3), and with
    ``jacobian`` the (N, 3, 3) world-space Jacobians d x' / d x."""
    xyz = np.ascontiguousarray(as_points(points).T)
    moved, jac = evaluate_soa(lattice, xyz, jacobian)
    if not jacobian:
        return moved.T.copy()
    return moved.T.copy(), jac.T.reshape(-1, 3, 3).copy()


def deform(lattice: Lattice, points: np.ndarray) -> np.ndarray:
    """Deformed world positions (N, 3) of world points (N, 3)."""
    return evaluate(lattice, points)


def jacobian(lattice: Lattice, points: np.ndarray) -> np.ndarray:
    """Analytic world-space Jacobians (N, 3, 3) of the deformation at world points (N, 3)."""
    return evaluate(lattice, points, jacobian=True)[1]


def rest_signature(lattice: Lattice) -> tuple:
    """What identifies a rest lattice (all but its control points), hashable."""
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
    """The factors of a fixed set of world points (N, 3) under one rest lattice.

    Valid for every lattice with the same rest grid, matrix, resolution and
    interpolation; only the control points may differ, and ``deform`` then
    costs one small matrix product per chunk. Memory per point: m*n + l + m + n
    floats, about 3 times that with derivatives.
    """

    def __init__(self, lattice: Lattice, points: np.ndarray, derivatives: bool = False):
        self.xyz = np.ascontiguousarray(as_points(points).T)
        self.derivatives = derivatives
        self._signature = rest_signature(lattice)
        self.factors = Factors.chunked(lattice, self.xyz, derivatives)

    def check(self, lattice: Lattice) -> None:
        """Raise RestLatticeChanged when ``lattice`` does not share the weights'
        rest lattice."""
        if rest_signature(lattice) != self._signature:
            raise RestLatticeChanged(
                "these FFD weights were computed for another rest lattice "
                "(matrix, grid, resolution or interpolation differ): compute them again"
            )

    def chunks(
        self, lattice: Lattice, jacobian: bool
    ) -> Iterator[tuple[slice, np.ndarray, np.ndarray | None]]:
        """Per chunk of the prepared points: (slice, deformed positions (3, n),
        Jacobians (9, n) or None), for work that goes on chunk by chunk while
        the chunk is still in the cache."""
        self.check(lattice)
        if jacobian and not self.derivatives:
            raise ValueError("these FFD weights hold no derivatives (derivatives=False)")
        operands = offset_operands(lattice)
        for s in range(0, self.xyz.shape[1], CHUNK):
            part = slice(s, s + CHUNK)
            factors = self.factors.columns(part, with_slopes=jacobian)
            d, j = apply_factors(lattice, operands, factors)
            yield part, np.add(self.xyz[:, part], d), j

    def _evaluate(self, lattice: Lattice, jacobian: bool):
        n = self.xyz.shape[1]
        moved = np.empty((3, n))
        jac = np.empty((9, n)) if jacobian else None
        for part, positions, j in self.chunks(lattice, jacobian):
            moved[:, part] = positions
            if jacobian:
                jac[:, part] = j
        return moved, jac

    def deform_soa(self, lattice: Lattice) -> np.ndarray:
        """Deformed world positions (3, N) of the prepared points."""
        return self._evaluate(lattice, False)[0]

    def deform(self, lattice: Lattice) -> np.ndarray:
        """Deformed world positions (N, 3) of the prepared points."""
        return self.deform_soa(lattice).T.copy()

    def deform_with_jacobian(self, lattice: Lattice) -> tuple[np.ndarray, np.ndarray | None]:
        """Deformed positions (3, N) and Jacobians as (9, N), world space."""
        return self._evaluate(lattice, True)
