"""Per-axis bases against Blender's formulas written out independently here."""

import numpy as np
import pytest

from spacewarp_addon.kernel.basis import axis_basis, bernstein_basis


def _blender_tap_weights(t, kind):
    """key_curve_position_weights (Blender's key.cc), transcribed."""
    t2, t3 = t * t, t * t * t
    if kind == "LINEAR":
        return np.stack([0 * t, 1 - t, t, 0 * t])
    if kind in ("CARDINAL", "CATMULL_ROM"):
        fc = 0.71 if kind == "CARDINAL" else 0.5
        return np.stack(
            [
                -fc * t3 + 2 * fc * t2 - fc * t,
                (2 - fc) * t3 + (fc - 3) * t2 + 1,
                (fc - 2) * t3 + (3 - 2 * fc) * t2 + fc * t,
                fc * t3 - fc * t2,
            ]
        )
    return np.stack(
        [
            -t3 / 6 + t2 / 2 - t / 2 + 1 / 6,
            t3 / 2 - t2 + 2 / 3,
            -t3 / 2 + t2 / 2 + t / 2 + 1 / 6,
            t3 / 6,
        ]
    )


def _blender_scatter(u, count, kind):
    """BKE_lattice_deform_data_eval_co's loop: taps i-1..i+2, each index clamped."""
    basis = np.zeros((count, len(u)))
    for n, x in enumerate(u):
        i = int(np.floor(x))
        w = _blender_tap_weights(np.array(x - i), kind)
        for a in range(4):
            basis[min(max(i - 1 + a, 0), count - 1), n] += w[a]
    return basis


@pytest.mark.parametrize("kind", ["LINEAR", "CARDINAL", "CATMULL_ROM", "BSPLINE"])
@pytest.mark.parametrize("count", [2, 3, 4, 7])
def test_blender_basis_equals_the_clamped_tap_scatter(kind, count):
    rng = np.random.default_rng(count)
    u = np.concatenate([rng.uniform(-3, count + 2, 400), np.arange(-2, count + 2, 0.5)])
    basis, slopes, fade, _ = axis_basis(u, count, kind)
    np.testing.assert_allclose(basis, _blender_scatter(u, count, kind), atol=1e-14)
    np.testing.assert_allclose(basis.sum(axis=0), 1.0, atol=1e-14)
    assert fade is None
    h = 1e-6
    numeric = (_blender_scatter(u + h, count, kind) - _blender_scatter(u - h, count, kind)) / (
        2 * h
    )
    smooth = np.abs(u - np.round(u)) > 1e-3  # linear has kinks at integers
    np.testing.assert_allclose(slopes[:, smooth], numeric[:, smooth], atol=1e-7)


@pytest.mark.parametrize("degree", [1, 3, 6, 9])
def test_bernstein_basis_and_slopes(degree):
    from math import comb

    s = np.linspace(0, 1, 101)
    basis, slopes = bernstein_basis(s, degree)
    expected = np.array(
        [comb(degree, i) * s**i * (1 - s) ** (degree - i) for i in range(degree + 1)]
    )
    np.testing.assert_allclose(basis, expected, atol=1e-13)
    h = 1e-6
    inner = (s > 2 * h) & (s < 1 - 2 * h)
    up, _ = bernstein_basis(s + h, degree)
    down, _ = bernstein_basis(s - h, degree)
    np.testing.assert_allclose(slopes[:, inner], ((up - down) / (2 * h))[:, inner], atol=1e-6)
    assert bernstein_basis(s, degree, derivatives=False)[1] is None


def test_bases_without_derivatives_are_the_same_bases():
    u = np.linspace(-1, 4, 50)
    for kind in ("BEZIER", "BSPLINE"):
        for outside in ("CLAMP", "EXTEND", "FALLOFF"):
            full = axis_basis(u, 4, kind, outside, 0.5)
            bare = axis_basis(u, 4, kind, outside, 0.5, derivatives=False)
            np.testing.assert_array_equal(full[0], bare[0])
            assert bare[1] is None
