"""The overlay builders: pure arrays that the viewport draw code uploads."""

import numpy as np

from spacewarp_addon.kernel import Lattice, StretchThresholds, cell_stretch, point_stretch
from spacewarp_addon.kernel.overlay import (
    BEYOND,
    DEFAULT_COLORS,
    FOLDED,
    OK,
    WARNING,
    lattice_cells,
    motion_paths,
    severity,
)

THRESHOLDS = StretchThresholds(shrink=0.5, stretch=2.0)


def _scaled(factors):
    lattice = Lattice.from_box([0, 0, 0], [1, 1, 1], resolution=(3, 3, 3), interpolation="LINEAR")
    return lattice.with_points(lattice.rest_points * factors)


def test_cell_severity_follows_the_thresholds():
    assert (severity(cell_stretch(_scaled([1.2, 1, 1]), THRESHOLDS), THRESHOLDS) == OK).all()
    # 1.8 is past 75% of the way to 2.0 in log scale (2 ** 0.75 = 1.68).
    assert (severity(cell_stretch(_scaled([1.8, 1, 1]), THRESHOLDS), THRESHOLDS) == WARNING).all()
    assert (severity(cell_stretch(_scaled([2.5, 1, 1]), THRESHOLDS), THRESHOLDS) == BEYOND).all()
    assert (severity(cell_stretch(_scaled([1, 0.4, 1]), THRESHOLDS), THRESHOLDS) == BEYOND).all()


def test_folded_cells_stand_out_and_colour_their_edges():
    lattice = Lattice.from_box([0, 0, 0], [1, 1, 1], resolution=(4, 2, 2), interpolation="LINEAR")
    points = lattice.rest_points.copy()
    points[2, :, :, 0], points[1, :, :, 0] = points[1, :, :, 0].copy(), points[2, :, :, 0].copy()
    folded = lattice.with_points(points)
    cells = severity(cell_stretch(folded, THRESHOLDS), THRESHOLDS)
    assert (cells[1] == FOLDED).all() and (cells[0] != FOLDED).all()
    geometry = lattice_cells(folded, cells)
    # 3 axes of edges over a 4 x 2 x 2 grid: 3*2*2 + 4*1*2 + 4*2*1 = 28 segments.
    assert geometry.lines.shape == (28, 2)
    assert geometry.line_positions.shape == (56, 3)
    assert geometry.line_colors.shape == (56, 4)
    folded_color = DEFAULT_COLORS[FOLDED]
    segments = geometry.line_positions.reshape(-1, 2, 3)
    colors = geometry.line_colors.reshape(-1, 2, 4)[:, 0]
    # The u edges of the middle cell (between the swapped layers) are folded-coloured.
    np.testing.assert_allclose(segments, folded.points.reshape(-1, 3)[_edge_pairs(folded)], atol=0)
    middle_u = (np.abs(segments[:, 0, 0] - segments[:, 1, 0]) > 0) & np.isclose(
        np.sort(segments[:, :, 0], axis=1), np.sort(points[1:3, 0, 0, 0])
    ).all(axis=1)
    assert middle_u.any()
    assert (colors[middle_u] == folded_color).all()


def _edge_pairs(lattice):
    from spacewarp_addon.kernel.overlay import _grid_edges

    return _grid_edges(lattice.resolution)[0]


def test_motion_paths_have_one_point_per_frame_and_control():
    rng = np.random.default_rng(0)
    frames, controls = 30, 4
    source = np.cumsum(rng.normal(size=(frames, controls, 3)), axis=0)
    lattice = Lattice.enclosing(source.reshape(-1, 3))
    warped_lattice = lattice.with_points(lattice.rest_points * [1.0, 2.6, 1.0])
    from spacewarp_addon.kernel import deform

    warped = deform(warped_lattice, source.reshape(-1, 3)).reshape(source.shape)
    points = severity(point_stretch(warped_lattice, source.reshape(-1, 3), THRESHOLDS), THRESHOLDS)
    geometry = motion_paths(source, warped, points.reshape(frames, controls))
    assert geometry.point_positions.shape == (frames * controls, 3)
    assert geometry.point_colors.shape == (frames * controls, 4)
    np.testing.assert_array_equal(geometry.point_positions, warped.reshape(-1, 3))
    # Two polylines per control (source and warped), frames - 1 segments each.
    assert geometry.lines.shape == (2 * controls * (frames - 1), 2)
    assert geometry.lines.max() < len(geometry.line_positions)
    assert (geometry.point_colors == DEFAULT_COLORS[BEYOND]).all()  # 2.6 times stretched
