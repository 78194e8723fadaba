"""The constraint math Spacewarp models Blender's Copy constraints with
(checked against Blender's own evaluation in tests/test_scene_bake.py)."""

import numpy as np

from spacewarp_addon.kernel.constraints import blend, copy_rotation, copy_scale


def _turn_z(angle, scale=(1.0, 1.0, 1.0), at=(0.0, 0.0, 0.0)):
    c, s = np.cos(angle), np.sin(angle)
    m = np.eye(4)
    m[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) * np.asarray(scale)[None, :]
    m[:3, 3] = at
    return m[None]


def test_blend_slerps_the_rotation_and_interpolates_scale_and_place():
    before = _turn_z(0.0, (1.0, 1.0, 1.0), (0, 0, 0))
    after = _turn_z(np.radians(80), (2.0, 2.0, 2.0), (1, 2, 3))
    np.testing.assert_allclose(blend(before, after, 0.0), before, atol=1e-12)
    np.testing.assert_allclose(blend(before, after, 1.0), after, atol=1e-12)
    half = blend(before, after, 0.25)
    np.testing.assert_allclose(
        half, _turn_z(np.radians(20), (1.25,) * 3, (0.25, 0.5, 0.75)), atol=1e-12
    )


def test_blend_takes_the_shorter_way_round():
    before, after = _turn_z(np.radians(-170)), _turn_z(np.radians(170))
    np.testing.assert_allclose(blend(before, after, 0.5), _turn_z(np.pi), atol=1e-12)


def test_copy_rotation_and_scale_keep_what_they_do_not_copy():
    owner = _turn_z(0.3, (2.0, 3.0, 4.0), (1, 1, 1))
    target = _turn_z(1.1, (0.5, 1.0, 8.0), (9, 9, 9))
    rotated = copy_rotation(owner, target)
    np.testing.assert_allclose(rotated, _turn_z(1.1, (2.0, 3.0, 4.0), (1, 1, 1)), atol=1e-12)
    scaled = copy_scale(owner, target, uniform=False)
    np.testing.assert_allclose(scaled, _turn_z(0.3, (0.5, 1.0, 8.0), (1, 1, 1)), atol=1e-12)
    uniform = copy_scale(owner, target, uniform=True)  # the cube root of the volume: 4**(1/3)
    np.testing.assert_allclose(uniform, _turn_z(0.3, (np.cbrt(4.0),) * 3, (1, 1, 1)), atol=1e-12)
