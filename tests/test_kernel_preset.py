"""Warp presets: round trips, the same relative warp on any box, and every bad field."""

import json

import numpy as np
import pytest

from spacewarp_addon.kernel import Lattice, deform
from spacewarp_addon.kernel.errors import InputError
from spacewarp_addon.kernel.preset import Preset


def _preset(animated=False):
    rng = np.random.default_rng(0)
    offsets = rng.uniform(-0.1, 0.1, size=(2 if animated else 1, 3, 4, 2, 3))
    times = np.array([0.0, 1.0]) if animated else np.array([0.0])
    return Preset((3, 4, 2), "BSPLINE", 0.2, "WORLD", times, offsets)


@pytest.mark.parametrize("animated", [False, True])
def test_round_trip(animated):
    preset = _preset(animated)
    again = Preset.from_json(preset.to_json())
    assert again.resolution == preset.resolution and again.animated == animated
    np.testing.assert_allclose(again.offsets, preset.offsets)
    np.testing.assert_allclose(again.offsets_at(0.5), preset.offsets.mean(axis=0))


def test_same_relative_warp_on_boxes_of_any_size():
    preset = _preset()
    rng = np.random.default_rng(1)
    fractions = rng.uniform(0, 1, size=(50, 3))
    results = []
    for center, size in (([0, 0, 0], [1, 1, 1]), ([5, -2, 1], [10, 3, 0.5])):
        box = Lattice.from_box(center, size, resolution=(3, 4, 2), interpolation="BSPLINE")
        points = (fractions - 0.5) * size + center
        warped = deform(preset.applied(box), points)
        results.append((warped - center) / size + 0.5)  # back to box fractions
    np.testing.assert_allclose(results[0], results[1], atol=1e-12)


def test_from_lattices_recovers_the_offsets():
    preset = _preset()
    box = Lattice.from_box([1, 2, 3], [2, 3, 4], resolution=(3, 4, 2))
    again = Preset.from_lattices([preset.applied(box)], [0.0], "BSPLINE", 0.2, "WORLD")
    np.testing.assert_allclose(again.offsets, preset.offsets, atol=1e-12)


GOOD = _preset().to_dict()


def _without(name):
    data = dict(GOOD)
    del data[name]
    return data


def _with(**changes):
    data = dict(GOOD)
    data.update(changes)
    return data


@pytest.mark.parametrize(
    ("data", "message"),
    [
        *[
            (_without(name), f"'{name}': missing")
            for name in (
                "version",
                "resolution",
                "interpolation",
                "padding",
                "orientation",
                "offsets",
            )
        ],
        (_with(format="other"), "'format'"),
        (_with(version=2), "'version': expected 1"),
        (_with(version="1"), "'version': expected int"),
        (_with(resolution=[3, 4]), "'resolution': expected 3 integers"),
        (_with(resolution=[3, 1, 2]), "'resolution': expected 3 integers"),
        (_with(resolution="3x4x2"), "'resolution': expected list"),
        (_with(interpolation="CUBIC"), "'interpolation': expected one of"),
        (_with(padding=-1), "'padding': expected a number from 0 to 10"),
        (_with(padding=True), "'padding': expected int or float"),
        (_with(orientation="LOCAL"), "'orientation': expected one of"),
        (_with(offsets=[[0.0]]), "'offsets': expected shape"),
        (_with(offsets="none"), "'offsets': expected"),
        (_with(keys=[]), "'keys': expected a list"),
        (
            _with(keys=[{"time": 2.0, "offsets": GOOD["offsets"]}]),
            r"'keys\[0\].time': expected 0 to 1",
        ),
        (_with(keys=[{"offsets": GOOD["offsets"]}]), r"'keys\[0\].time': missing"),
        (
            _with(
                keys=[
                    {"time": 0.5, "offsets": GOOD["offsets"]},
                    {"time": 0.2, "offsets": GOOD["offsets"]},
                ]
            ),
            "times must increase",
        ),
        ([1, 2], "must be a JSON object"),
    ],
)
def test_every_bad_field_is_named(data, message):
    with pytest.raises(InputError, match=message):
        Preset.from_dict(data)


def test_not_json():
    with pytest.raises(InputError, match="not valid JSON"):
        Preset.from_json("{resolution: 4")
    assert json.loads(_preset().to_json())["format"] == "spacewarp-preset"


def test_a_lattice_over_blender_s_point_limit_is_refused_up_front():
    # Blender lowers the longest axis of a lattice past 32,000 points in all
    # (BKE_lattice_resize): 32 x 32 x 32 would load as 31 x 32 x 32.
    offsets = np.zeros((32, 32, 32, 3)).tolist()
    with pytest.raises(InputError, match=r"'resolution': 32 x 32 x 32 is 32,768 points.*32,000"):
        Preset.from_dict(_with(resolution=[32, 32, 32], offsets=offsets))
    with pytest.raises(InputError, match="64 x 64 x 8 is 32,768 points"):
        Preset.from_dict(_with(resolution=[64, 64, 8]))
    largest = Preset.from_dict(
        _with(resolution=[40, 40, 20], offsets=np.zeros((40, 40, 20, 3)).tolist())
    )
    assert largest.resolution == (40, 40, 20)


def test_key_points_are_the_preset_applied_at_each_key():
    rng = np.random.default_rng(2)
    offsets = rng.uniform(-0.1, 0.1, size=(4, 3, 4, 2, 3))
    preset = Preset((3, 4, 2), "BEZIER", 0.1, "WORLD", np.array([0, 0.2, 0.7, 1.0]), offsets)
    box = Lattice.from_box([1, -2, 0.5], [4, 2, 1], resolution=(3, 4, 2))
    points = preset.key_points(box)
    for k, time in enumerate(preset.times):
        np.testing.assert_allclose(points[k], preset.applied(box, time).points, atol=1e-12)


def test_thinned_keys_keep_the_ends_and_state_the_largest_distance():
    from spacewarp_addon.kernel.preset import thinned_keys

    times = np.arange(50.0)
    points = np.zeros((50, 2, 3))
    points[:, 1, 2] = np.sin(times)  # one point moving up and down, metres
    kept, error = thinned_keys(times, points, 10)
    assert len(kept) == 10 and kept[0] == 0 and kept[-1] == 49
    between = np.interp(times, times[kept], points[kept, 1, 2])
    assert error == pytest.approx(np.abs(between - points[:, 1, 2]).max())
    assert error > 0.5
    all_kept, none = thinned_keys(times, points, 50)
    assert len(all_kept) == 50 and none == 0.0
