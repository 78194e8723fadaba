"""Random smooth warps for crowd variations (kernel, NumPy only)."""

import numpy as np
import pytest

from spacewarp_addon.kernel import Lattice, StretchThresholds, cell_stretch
from spacewarp_addon.kernel.variations import draw_variation, smooth_offsets

REST = Lattice.from_box([0, 0, 1], [2, 6, 1.8], resolution=(4, 5, 4), interpolation="BEZIER")


def test_offsets_are_smooth_centred_and_of_the_asked_amount():
    offsets = smooth_offsets((5, 5, 5), np.random.default_rng(3), 0.05)
    assert np.abs(offsets).max() == pytest.approx(0.05)
    np.testing.assert_allclose(offsets.reshape(-1, 3).mean(axis=0), 0, atol=1e-12)
    raw = np.random.default_rng(3).standard_normal((5, 5, 5, 3))
    # Smoothed: neighbours differ far less than independent draws would.
    step = np.abs(np.diff(offsets, axis=0)).mean() / np.abs(offsets).mean()
    raw_step = np.abs(np.diff(raw, axis=0)).mean() / np.abs(raw).mean()
    assert step < 0.5 * raw_step
    flat = smooth_offsets((5, 5, 5), np.random.default_rng(3), 0.05, ground_plane=True)
    assert np.all(flat[..., 2] == 0)


def test_draws_stay_within_the_limits_are_distinct_and_reproducible():
    thresholds = StretchThresholds()
    lattices = []
    for seed in range(20):
        lattice, stretch, draws = draw_variation(REST, np.random.default_rng(seed), 0.04)
        cells = cell_stretch(lattice, thresholds)
        assert not cells.warns.any() and not cells.folded.any()
        assert stretch == pytest.approx(cells.max_stretch.max())
        assert 1 <= draws
        lattices.append(lattice.points)
        again, _, _ = draw_variation(REST, np.random.default_rng(seed), 0.04)
        np.testing.assert_array_equal(again.points, lattice.points)
    flat = np.array(lattices).reshape(20, -1)
    distances = np.linalg.norm(flat[:, None] - flat[None], axis=-1)
    assert distances[~np.eye(20, dtype=bool)].min() > 1e-3


def test_an_amount_no_draw_can_keep_within_the_limits_is_refused():
    with pytest.raises(ValueError, match="ask for a smaller amount"):
        draw_variation(REST, np.random.default_rng(0), 0.45)
    with pytest.raises(ValueError, match="amount"):
        draw_variation(REST, np.random.default_rng(0), 0.0)
