"""Matrix warps: orthonormal proper rotations, kept scale, folds, Gram-Schmidt, prepared warps."""

import numpy as np
import pytest
from lattice_cases import jittered, points_around, random_matrices, transformed_lattice

from spacewarp_addon.kernel import (
    Lattice,
    MatrixWarp,
    deform,
    gram_schmidt_rotation,
    jacobian,
    polar_rotation,
    warp_matrices,
)


def _assert_proper_rotations(rotations, atol=1e-12):
    eye = np.broadcast_to(np.eye(3), rotations.shape)
    np.testing.assert_allclose(rotations @ rotations.transpose(0, 2, 1), eye, atol=atol)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=atol)


def test_polar_rotation_is_the_nearest_rotation():
    rng = np.random.default_rng(10)
    m = np.eye(3) + rng.normal(scale=0.4, size=(5000, 3, 3))
    m = m[np.linalg.det(m) > 0.05]
    rotations, folded = polar_rotation(m)
    _assert_proper_rotations(rotations)
    u, _, vt = np.linalg.svd(m)
    np.testing.assert_allclose(rotations, u @ vt, atol=1e-11)
    assert not folded.any()
    # Symmetric positive factor: R^T M is symmetric.
    s = rotations.transpose(0, 2, 1) @ m
    np.testing.assert_allclose(s, s.transpose(0, 2, 1), atol=1e-11)


def test_polar_rotation_of_folds_is_proper_and_reported():
    rng = np.random.default_rng(11)
    m = rng.normal(size=(300, 3, 3))
    m[:100] *= np.sign(np.linalg.det(m[:100]))[:, None, None] * -1  # mirrored
    m[100:110] = 0.0  # collapsed
    m[110:120, :, 2] = m[110:120, :, 0]  # rank 2
    rotations, folded = polar_rotation(m)
    _assert_proper_rotations(rotations)
    assert folded[:120].all()
    assert (
        folded[120:]
        == (
            np.linalg.det(m[120:])
            <= 1e-6 * ((np.linalg.norm(m[120:], axis=(1, 2)) / np.sqrt(3)) ** 3)
        )
    ).all()
    # A mirrored matrix's nearest proper rotation flips its weakest singular direction.
    u, _, vt = np.linalg.svd(m[:100])
    u[:, :, 2] *= -1
    np.testing.assert_allclose(rotations[:100], u @ vt, atol=1e-10)


def test_warped_matrices_are_proper_keep_scale_and_follow_the_positions():
    rng = np.random.default_rng(12)
    lattice = jittered(transformed_lattice(rng), rng, amount=0.3)
    points = points_around(lattice, rng, n=5000, spread=1.3)
    matrices = random_matrices(rng, points)
    warped = warp_matrices(lattice, matrices)
    out = warped.matrices
    np.testing.assert_allclose(out[:, :3, 3], deform(lattice, points), atol=1e-13)
    np.testing.assert_array_equal(out[:, 3], matrices[:, 3])
    np.testing.assert_allclose(
        np.linalg.norm(out[:, :3, :3], axis=1),
        np.linalg.norm(matrices[:, :3, :3], axis=1),
        atol=1e-12,
    )
    rotations = out[:, :3, :3] / np.linalg.norm(out[:, :3, :3], axis=1)[:, None, :]
    _assert_proper_rotations(rotations, atol=1e-12)
    # The rotation is the nearest one to the deformed axes J @ R.
    r0 = matrices[:, :3, :3] / np.linalg.norm(matrices[:, :3, :3], axis=1)[:, None, :]
    u, _, vt = np.linalg.svd(jacobian(lattice, points) @ r0)
    np.testing.assert_allclose(rotations, u @ vt, atol=1e-10)
    np.testing.assert_array_equal(warped.outside, lattice.outside_distance(points) > 0)


def test_folding_lattice_is_reported_not_mirrored():
    lattice = Lattice.from_box([0, 0, 0], [2, 2, 2], resolution=(2, 2, 2))
    folded_points = lattice.rest_points.copy()
    folded_points[..., 0] *= -1.0  # mirror the whole lattice in X
    mirrored = lattice.with_points(folded_points)
    rng = np.random.default_rng(13)
    matrices = random_matrices(rng, rng.uniform(-0.9, 0.9, size=(200, 3)))
    warped = warp_matrices(mirrored, matrices)
    assert warped.folded.all()
    rot = (
        warped.matrices[:, :3, :3] / np.linalg.norm(warped.matrices[:, :3, :3], axis=1)[:, None, :]
    )
    _assert_proper_rotations(rot, atol=1e-10)
    assert np.isfinite(warped.matrices).all()


@pytest.mark.parametrize("keep_axis", [0, 1, 2])
def test_gram_schmidt_keeps_the_chosen_deformed_axis(keep_axis):
    rng = np.random.default_rng(14)
    lattice = jittered(transformed_lattice(rng), rng, amount=0.3)
    points = points_around(lattice, rng, n=2000, spread=1.0)
    matrices = random_matrices(rng, points)
    warped = warp_matrices(lattice, matrices, keep_axis=keep_axis).matrices
    scale = np.linalg.norm(matrices[:, :3, :3], axis=1)
    np.testing.assert_allclose(np.linalg.norm(warped[:, :3, :3], axis=1), scale, atol=1e-12)
    rot = warped[:, :3, :3] / scale[:, None, :]
    _assert_proper_rotations(rot, atol=1e-12)
    original_axis = matrices[:, :3, keep_axis] / scale[:, [keep_axis]]
    deformed_axis = np.einsum("nij,nj->ni", jacobian(lattice, points), original_axis)
    deformed_axis /= np.linalg.norm(deformed_axis, axis=1)[:, None]
    np.testing.assert_allclose(rot[:, :, keep_axis], deformed_axis, atol=1e-12)


def test_gram_schmidt_handles_parallel_axes():
    axes = np.array([[[1.0, 2.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]])  # x parallel to y
    rot = gram_schmidt_rotation(axes, 0)
    _assert_proper_rotations(rot)


def test_matrix_warp_prepared_matches_one_shot():
    rng = np.random.default_rng(15)
    base = transformed_lattice(rng, interpolation="BSPLINE")
    matrices = random_matrices(rng, points_around(base, rng, n=10000, spread=1.3))
    prepared = MatrixWarp(base, matrices)
    for _ in range(2):
        edited = jittered(base, rng, 0.35)
        np.testing.assert_allclose(
            prepared.warp(edited).matrices, warp_matrices(edited, matrices).matrices, atol=1e-12
        )
    kept = MatrixWarp(base, matrices, keep_axis=1)
    edited = jittered(base, rng, 0.35)
    np.testing.assert_allclose(
        kept.warp(edited).matrices,
        warp_matrices(edited, matrices, keep_axis=1).matrices,
        atol=1e-12,
    )
