"""Lattices and points shared by the kernel tests (NumPy only)."""

import numpy as np

from spacewarp_addon.kernel import Lattice
from spacewarp_addon.kernel.lattice import rest_grid


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def transformed_lattice(rng, resolution=(4, 3, 5), interpolation="BEZIER", **options):
    """An undeformed lattice with a rotated, scaled, offset matrix and a grid
    that is not -0.5..0.5 (like a resized bare Blender lattice datablock)."""
    res = np.array(resolution)
    matrix = np.eye(4)
    matrix[:3, :3] = random_rotation(rng) * rng.uniform(0.5, 2.0, size=3)
    matrix[:3, 3] = rng.normal(size=3)
    start = -0.5 * (res - 1.0)
    step = np.ones(3)
    rest = rest_grid(matrix, start, step, tuple(res))
    return Lattice(matrix, start, step, rest, interpolation, **options)


def jittered(lattice: Lattice, rng, amount=0.15) -> Lattice:
    """The lattice with every control point moved randomly by up to ``amount``
    of the box's smallest cell."""
    cell = (lattice.box_size / (np.array(lattice.resolution) - 1)).min()
    return lattice.with_displacements(
        rng.uniform(-amount, amount, size=lattice.points.shape) * cell
    )


def points_around(lattice: Lattice, rng, n=500, spread=1.6) -> np.ndarray:
    """World points spread over ``spread`` times the box: inside and outside."""
    u = rng.uniform(-(spread - 1) / 2, 1 + (spread - 1) / 2, size=(n, 3))
    local = lattice.grid_start + u * lattice.box_extent_local
    m = lattice.matrix_world
    return local @ m[:3, :3].T + m[:3, 3]


def random_matrices(rng, positions) -> np.ndarray:
    """(N, 4, 4) world matrices with random rotations and positive scales at positions."""
    n = len(positions)
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    flip = np.linalg.det(q) < 0
    q[flip, :, 0] *= -1
    out = np.zeros((n, 4, 4))
    out[:, :3, :3] = q * rng.uniform(0.3, 3.0, size=(n, 1, 3))
    out[:, :3, 3] = positions
    out[:, 3, 3] = 1.0
    return out
