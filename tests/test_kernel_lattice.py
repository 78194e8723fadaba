"""Lattice construction, enclosing boxes, stretch metrics and every bad input."""

import numpy as np
import pytest
from lattice_cases import random_rotation

from spacewarp_addon.kernel import (
    FFDWeights,
    Lattice,
    StretchThresholds,
    cell_stretch,
    deform,
    point_stretch,
    warp_matrices,
)


def _box_coordinates(lattice, points):
    """Points in box fractions 0..1 per axis."""
    return lattice.parameters(points) / (np.array(lattice.resolution) - 1)


def test_enclosing_axis_aligned_box_contains_every_point_with_padding():
    rng = np.random.default_rng(20)
    points = rng.normal(size=(1000, 3)) * [3.0, 1.0, 0.5] + [10, -2, 1]
    lattice = Lattice.enclosing(points, padding=0.1)
    s = _box_coordinates(lattice, points)
    assert np.all((s >= 0) & (s <= 1))
    extent = points.max(0) - points.min(0)
    np.testing.assert_allclose(lattice.box_size, extent * 1.2, rtol=1e-12)
    # Padding: 10% of the extent free on each side.
    margin = 0.1 / 1.2
    np.testing.assert_allclose(s.min(0), margin, atol=1e-12)
    np.testing.assert_allclose(s.max(0), 1 - margin, atol=1e-12)
    np.testing.assert_allclose(lattice.rest_points, lattice.points)


def test_enclosing_box_aligned_with_an_orientation():
    rng = np.random.default_rng(21)
    rotation = random_rotation(rng)
    local = rng.uniform(-1, 1, size=(500, 3)) * [4.0, 1.0, 2.0]
    points = local @ rotation.T + [1, 2, 3]
    lattice = Lattice.enclosing(points, orientation=rotation, padding=0.0)
    s = _box_coordinates(lattice, points)
    assert np.all((s >= -1e-12) & (s <= 1 + 1e-12))
    axes = lattice.matrix_world[:3, :3] / np.linalg.norm(lattice.matrix_world[:3, :3], axis=0)
    np.testing.assert_allclose(axes, rotation, atol=1e-12)
    np.testing.assert_allclose(lattice.box_size, local.max(0) - local.min(0), rtol=1e-12)


def test_flat_motion_and_a_single_point_still_get_a_box_with_volume():
    rng = np.random.default_rng(22)
    walk = np.column_stack([np.linspace(0, 5, 200), rng.uniform(-0.1, 0.1, 200), np.zeros(200)])
    lattice = Lattice.enclosing(walk, padding=0.05, min_thickness=0.1)
    assert lattice.box_size[2] >= 0.1 * 5.0
    assert np.all((_box_coordinates(lattice, walk) >= 0) & (_box_coordinates(lattice, walk) <= 1))
    still = Lattice.enclosing(np.array([[1.0, 2.0, 3.0]]), min_size=0.5, padding=0.0)
    np.testing.assert_allclose(still.box_size, 0.5)
    np.testing.assert_allclose(still.box_center, [1, 2, 3])


def test_cell_stretch_follows_the_thresholds():
    lattice = Lattice.from_box([0, 0, 0], [1, 1, 1], resolution=(3, 3, 3))
    rest = lattice.rest_points
    thresholds = StretchThresholds(shrink=0.5, stretch=2.0)
    report = cell_stretch(lattice, thresholds)
    assert report.max_stretch.shape == (2, 2, 2)
    np.testing.assert_allclose(report.max_stretch, 1.0, atol=1e-12)
    assert not report.warns.any()

    stretched = cell_stretch(lattice.with_points(rest * [2.5, 1.0, 1.0]), thresholds)
    np.testing.assert_allclose(stretched.max_stretch, 2.5, atol=1e-12)
    assert stretched.stretched.all() and not stretched.shrunk.any()

    shrunk = cell_stretch(lattice.with_points(rest * [1.0, 0.4, 1.0]), thresholds)
    np.testing.assert_allclose(shrunk.min_stretch, 0.4, atol=1e-12)
    np.testing.assert_allclose(shrunk.volume_ratio, 0.4, atol=1e-12)
    assert shrunk.shrunk.all() and not shrunk.stretched.any()

    # Just inside the limits: no warning.
    mild = cell_stretch(lattice.with_points(rest * [1.9, 0.6, 1.0]), thresholds)
    assert not mild.warns.any()


def test_folded_cells_are_always_flagged():
    lattice = Lattice.from_box([0, 0, 0], [1, 1, 1], resolution=(4, 2, 2), interpolation="LINEAR")
    points = lattice.rest_points.copy()
    points[2, :, :, 0], points[1, :, :, 0] = points[1, :, :, 0].copy(), points[2, :, :, 0].copy()
    report = cell_stretch(lattice.with_points(points), StretchThresholds(0.01, 100.0))
    assert report.folded[1].all()
    assert not report.folded[0].any() and not report.folded[2].any()
    assert (report.volume_ratio[1] < 0).all()


def test_point_stretch_of_an_affine_warp_are_its_singular_values():
    rng = np.random.default_rng(23)
    lattice = Lattice.from_box([0, 0, 0], [2, 2, 2], interpolation="BEZIER")
    linear = np.eye(3) + rng.normal(scale=0.3, size=(3, 3))
    warped = lattice.with_points(lattice.rest_points @ linear.T)
    report = point_stretch(warped, rng.uniform(-1, 1, size=(50, 3)))
    sv = np.linalg.svd(linear, compute_uv=False)
    np.testing.assert_allclose(report.max_stretch, sv[0], atol=1e-12)
    np.testing.assert_allclose(report.min_stretch, sv[2], atol=1e-12)
    np.testing.assert_allclose(report.volume_ratio, np.linalg.det(linear), atol=1e-12)


# -- bad input ---------------------------------------------------------------

GOOD = Lattice.from_box([0, 0, 0], [1, 1, 1])


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Lattice.from_box([0, 0, 0], [1, 1, 1], resolution=(1, 4, 4)), "at least 2"),
        (lambda: GOOD.with_points(np.zeros((4, 1, 4, 3))), "at least 2"),
        (lambda: GOOD.with_points(np.zeros((4, 4, 4))), r"\(l, m, n, 3\)"),
        (
            lambda: GOOD.with_points(np.where(GOOD.points > 0.4, np.nan, GOOD.points)),
            "non-finite",
        ),
        (lambda: Lattice.from_box([0, 0, 0], [1, 0, 1]), "zero size"),
        (lambda: Lattice.from_box([0, 0, 0], [1, 1]), "3 values"),
        (lambda: Lattice.from_box([0, 0, np.inf], [1, 1, 1]), "non-finite"),
        (lambda: Lattice.from_box([0, 0, 0], [1, 1, 1], interpolation="CUBIC"), "CUBIC"),
        (lambda: Lattice.from_box([0, 0, 0], [1, 1, 1], outside="WRAP"), "WRAP"),
        (lambda: Lattice.from_box([0, 0, 0], [1, 1, 1], falloff=0.0), "falloff"),
        (
            lambda: Lattice.from_box([0, 0, 0], [1, 1, 1], orientation=np.diag([1, 1, -1.0])),
            "proper rotation",
        ),
        (
            lambda: Lattice(np.diag([1.0, 1.0, 0.0, 1.0]), [0, 0, 0], [1, 1, 1], GOOD.points),
            "zero size",
        ),
        (
            lambda: Lattice(np.eye(4), [0, 0, 0], [1, 0, 1], GOOD.points),
            "zero size",
        ),
        (lambda: Lattice(np.eye(3), [0, 0, 0], [1, 1, 1], GOOD.points), r"\(4, 4\)"),
        (lambda: Lattice.enclosing(np.zeros((0, 3))), "N >= 1"),
        (lambda: Lattice.enclosing(np.zeros((5, 2))), r"\(N, 3\)"),
        (lambda: Lattice.enclosing(np.array([[0, 0, np.nan]])), "non-finite"),
        (lambda: deform(GOOD, np.zeros((5, 2))), r"\(N, 3\)"),
        (lambda: deform(GOOD, np.array([[np.nan, 0, 0]])), "non-finite"),
        (lambda: warp_matrices(GOOD, np.zeros((5, 3, 3))), r"\(N, 4, 4\)"),
        (lambda: warp_matrices(GOOD, np.full((1, 4, 4), np.nan)), "non-finite"),
        (lambda: warp_matrices(GOOD, np.eye(4)[None], keep_axis=3), "keep_axis"),
        (lambda: FFDWeights(GOOD, np.zeros((3, 4))), r"\(N, 3\)"),
        (lambda: StretchThresholds(shrink=2.0, stretch=3.0), "shrink"),
    ],
)
def test_bad_input_raises_a_clear_value_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_lattice_arrays_are_read_only():
    with pytest.raises(ValueError):
        GOOD.points[0, 0, 0, 0] = 5.0
