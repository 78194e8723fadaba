"""The FFD kernel: identity, affine precision, Jacobians, the textbook sum, outside modes."""

from itertools import product
from math import comb

import numpy as np
import pytest
from lattice_cases import jittered, points_around, random_matrices, transformed_lattice

from spacewarp_addon.kernel import (
    INTERPOLATIONS,
    OUTSIDE_MODES,
    FFDWeights,
    Lattice,
    deform,
    evaluate,
    jacobian,
    warp_matrices,
)

ALL_MODES = list(product(INTERPOLATIONS, OUTSIDE_MODES))


@pytest.mark.parametrize(("interpolation", "outside"), ALL_MODES)
def test_undeformed_lattice_is_identity_for_points_and_matrices(interpolation, outside):
    rng = np.random.default_rng(1)
    lattice = transformed_lattice(rng, interpolation=interpolation, outside=outside)
    points = points_around(lattice, rng, n=2000, spread=3.0)
    assert (lattice.outside_distance(points) > 0).any()
    assert (lattice.outside_distance(points) == 0).any()
    moved, jac = evaluate(lattice, points, jacobian=True)
    np.testing.assert_allclose(moved, points, rtol=0, atol=1e-12)
    np.testing.assert_allclose(jac, np.broadcast_to(np.eye(3), jac.shape), rtol=0, atol=1e-12)
    matrices = random_matrices(rng, points)
    warped = warp_matrices(lattice, matrices)
    np.testing.assert_allclose(warped.matrices, matrices, rtol=0, atol=1e-12)
    assert not warped.folded.any()


def _affine_lattice(interpolation, outside="CLAMP", seed=2):
    rng = np.random.default_rng(seed)
    lattice = transformed_lattice(rng, interpolation=interpolation, outside=outside)
    linear = np.eye(3) + rng.normal(scale=0.3, size=(3, 3))
    offset = rng.normal(size=3)
    return lattice.with_points(lattice.rest_points @ linear.T + offset), linear, offset, rng


@pytest.mark.parametrize("interpolation", ["BEZIER", "LINEAR"])
def test_affine_deformation_is_reproduced_exactly_inside(interpolation):
    lattice, linear, offset, rng = _affine_lattice(interpolation)
    points = points_around(lattice, rng, n=3000, spread=1.0)
    moved, jac = evaluate(lattice, points, jacobian=True)
    np.testing.assert_allclose(moved, points @ linear.T + offset, rtol=0, atol=1e-11)
    np.testing.assert_allclose(jac, np.broadcast_to(linear, jac.shape), rtol=0, atol=1e-11)


@pytest.mark.parametrize("interpolation", ["BEZIER", "LINEAR"])
def test_affine_deformation_extends_exactly_outside_in_extend_mode(interpolation):
    lattice, linear, offset, rng = _affine_lattice(interpolation, outside="EXTEND")
    points = points_around(lattice, rng, n=3000, spread=2.5)
    assert (lattice.outside_distance(points) > 0).mean() > 0.5
    np.testing.assert_allclose(
        deform(lattice, points), points @ linear.T + offset, rtol=0, atol=1e-10
    )


@pytest.mark.parametrize(("interpolation", "outside"), ALL_MODES)
def test_analytic_jacobian_matches_central_differences(interpolation, outside):
    rng = np.random.default_rng(3)
    lattice = jittered(transformed_lattice(rng, interpolation=interpolation, outside=outside), rng)
    points = points_around(lattice, rng, n=400, spread=1.5)
    h = 1e-6 * lattice.diagonal
    numeric = np.empty((len(points), 3, 3))
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        numeric[:, :, k] = (deform(lattice, points + step) - deform(lattice, points - step)) / (
            2 * h
        )
    analytic = jacobian(lattice, points)
    # Linear, clamped and falloff fields have kinks on cell faces and box faces;
    # a random point lies within h of one with negligible probability.
    np.testing.assert_allclose(analytic, numeric, rtol=0, atol=2e-6)


def _textbook_ffd(lattice, points):
    """Sederberg & Parry: X = sum_ijk C(l,i)C(m,j)C(n,k) s^i (1-s)^(l-i) ... P_ijk,
    in the absolute form, with s, t, u the box coordinates of the point."""
    l, m, n = (c - 1 for c in lattice.resolution)
    inverse = np.linalg.inv(lattice.matrix_world)
    out = []
    for x in points:
        local = inverse[:3, :3] @ x + inverse[:3, 3]
        s, t, u = (local - lattice.grid_start) / lattice.box_extent_local
        total = np.zeros(3)
        for i in range(l + 1):
            bi = comb(l, i) * s**i * (1 - s) ** (l - i)
            for j in range(m + 1):
                bj = comb(m, j) * t**j * (1 - t) ** (m - j)
                for k in range(n + 1):
                    bk = comb(n, k) * u**k * (1 - u) ** (n - k)
                    total += bi * bj * bk * lattice.points[i, j, k]
        out.append(total)
    return np.array(out)


@pytest.mark.parametrize("resolution", [(2, 2, 2), (4, 4, 4), (3, 5, 6)])
def test_bezier_agrees_with_textbook_triple_sum(resolution):
    rng = np.random.default_rng(4)
    lattice = jittered(transformed_lattice(rng, resolution=resolution), rng, amount=0.4)
    points = points_around(lattice, rng, n=200, spread=1.0)
    np.testing.assert_allclose(
        deform(lattice, points), _textbook_ffd(lattice, points), rtol=0, atol=1e-12
    )


def test_clamp_translates_outside_points_by_the_nearest_face():
    rng = np.random.default_rng(5)
    lattice = jittered(Lattice.from_box([0, 0, 0], [2, 2, 2], interpolation="BEZIER"), rng, 0.3)
    face = np.array([[1.0, 0.2, -0.3], [-1.0, 0.5, 0.9], [0.1, 1.0, 0.4]])
    direction = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    far = face + 3.0 * direction
    np.testing.assert_allclose(
        deform(lattice, far) - far, deform(lattice, face) - face, rtol=0, atol=1e-12
    )
    # Translated, never rotated: the Jacobian outside is the identity along the overshoot.
    jac = jacobian(lattice, far)
    for p in range(3):
        axis = np.flatnonzero(direction[p])[0]
        np.testing.assert_allclose(jac[p][:, axis], np.eye(3)[:, axis], atol=1e-12)


def test_extend_is_continuous_in_value_and_jacobian_across_faces():
    rng = np.random.default_rng(6)
    lattice = jittered(Lattice.from_box([0, 0, 0], [2, 2, 2], outside="EXTEND"), rng, 0.3)
    on_face = np.column_stack([np.ones(50), rng.uniform(-0.9, 0.9, (50, 2))])
    eps = np.array([1e-7, 0, 0])
    inside, outside = on_face - eps, on_face + eps
    np.testing.assert_allclose(deform(lattice, inside), deform(lattice, outside), atol=1e-6)
    np.testing.assert_allclose(jacobian(lattice, inside), jacobian(lattice, outside), atol=1e-5)


def test_falloff_leaves_far_points_unwarped_and_fades_smoothly():
    rng = np.random.default_rng(7)
    base = Lattice.from_box([0, 0, 0], [2, 2, 2], outside="FALLOFF", falloff=0.25)
    lattice = jittered(base, rng, 0.3)
    clamped = lattice.__class__(
        lattice.matrix_world, lattice.grid_start, lattice.grid_step, lattice.points
    )
    inside = points_around(lattice, rng, n=300, spread=1.0)
    np.testing.assert_allclose(deform(lattice, inside), deform(clamped, inside), atol=1e-12)
    # Border width: 0.25 of the box size (2.0) = 0.5 world units past each face.
    far = np.array([[1.6, 0.0, 0.0], [0.0, -1.51, 0.3], [3.0, 3.0, 3.0]])
    np.testing.assert_array_equal(deform(lattice, far), far)
    ramp = np.column_stack([np.linspace(1.0, 1.5, 101), np.full(101, 0.3), np.full(101, -0.2)])
    offsets = np.linalg.norm(deform(lattice, ramp) - ramp, axis=1)
    assert offsets[0] > 0 and offsets[-1] == 0
    assert np.all(np.diff(offsets) <= 1e-12), "fades monotonically along a straight ramp"
    assert np.abs(np.diff(offsets, 2)).max() < 0.01 * offsets[0], "no jumps in slope"


def test_outside_distance_is_the_world_distance_to_the_box():
    lattice = Lattice.from_box([1, 0, 0], [2, 4, 6])
    points = np.array([[1, 0, 0], [3, 0, 0], [1, -5, 0], [3.0, 3.0, 4.0], [2.0, 2.0, 3.0]])
    np.testing.assert_allclose(
        lattice.outside_distance(points), [0.0, 1.0, 3.0, np.sqrt(1 + 1 + 1), 0.0], atol=1e-12
    )


@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_prepared_weights_match_one_shot_evaluation(interpolation):
    rng = np.random.default_rng(8)
    base = transformed_lattice(rng, interpolation=interpolation)
    points = points_around(base, rng, n=20000, spread=1.4)
    weights = FFDWeights(base, points, derivatives=True)
    for _ in range(2):
        edited = jittered(base, rng, 0.4)
        moved, jac_soa = weights.deform_with_jacobian(edited)
        moved = moved.T
        np.testing.assert_allclose(weights.deform(edited), deform(edited, points), atol=1e-13)
        np.testing.assert_allclose(moved, deform(edited, points), atol=1e-13)
        np.testing.assert_allclose(
            jac_soa.T.reshape(-1, 3, 3), jacobian(edited, points), atol=1e-12
        )


def test_prepared_weights_refuse_another_rest_lattice():
    rng = np.random.default_rng(9)
    base = transformed_lattice(rng)
    weights = FFDWeights(base, points_around(base, rng, n=10))
    other = Lattice.from_box([0, 0, 0], [1, 1, 1], resolution=base.resolution)
    with pytest.raises(ValueError, match="another rest lattice"):
        weights.deform(other)
    with pytest.raises(ValueError, match="no derivatives"):
        weights.deform_with_jacobian(base)
