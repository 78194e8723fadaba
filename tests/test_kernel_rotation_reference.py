"""The kernel's rotation conversions against an independent reference
(``scipy.spatial.transform.Rotation``) on random rotations, every Euler order."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from spacewarp_addon.kernel.rotation import (
    EULER_ORDERS,
    axis_angle_to_matrix,
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quaternion,
    quaternion_to_matrix,
    rotation_angle,
)

RNG = np.random.default_rng(7)
REFERENCE = Rotation.random(500, random_state=11)


def test_all_six_orders_are_covered():
    assert sorted(EULER_ORDERS) == sorted(["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_both_ways_match_scipy(order):
    # Blender's XYZ applies X first, then Y, then Z: scipy's extrinsic "xyz".
    angles = RNG.uniform(-np.pi, np.pi, (500, 3))
    ordered = angles[:, ["XYZ".index(a) for a in order]]
    expected = Rotation.from_euler(order.lower(), ordered).as_matrix()
    np.testing.assert_allclose(euler_to_matrix(angles, order), expected, atol=1e-13)
    back = matrix_to_euler(REFERENCE.as_matrix(), order)
    np.testing.assert_allclose(euler_to_matrix(back, order), REFERENCE.as_matrix(), atol=1e-12)


def test_quaternions_and_axis_angles_match_scipy():
    xyzw = REFERENCE.as_quat()
    wxyz = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    matrices = REFERENCE.as_matrix()
    np.testing.assert_allclose(quaternion_to_matrix(wxyz), matrices, atol=1e-13)
    got = matrix_to_quaternion(matrices)
    same_sign = np.sign(np.sum(got * wxyz, axis=1))[:, None]
    np.testing.assert_allclose(got * same_sign, wxyz, atol=1e-12)
    rotvec = REFERENCE.as_rotvec()
    angle = np.linalg.norm(rotvec, axis=1)
    axis_angles = np.column_stack([angle, rotvec / angle[:, None]])
    np.testing.assert_allclose(axis_angle_to_matrix(axis_angles), matrices, atol=1e-13)


def test_quaternions_of_half_turns_and_near_them_match_scipy():
    """Where w vanishes (half turns about any axis, and within 1e-9 of one) the
    quaternion is read from its largest other component: each of the four
    branches of Shepperd's method is taken and agrees with the reference."""
    axes = np.vstack([np.eye(3), RNG.normal(size=(50, 3))])
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    angles = np.concatenate([np.full(len(axes), np.pi), np.pi - RNG.uniform(0, 1e-9, len(axes))])
    rotations = Rotation.from_rotvec(np.vstack([axes, axes]) * angles[:, None])
    xyzw = rotations.as_quat()
    wxyz = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    got = matrix_to_quaternion(rotations.as_matrix())
    same_sign = np.sign(np.sum(got * wxyz, axis=1))[:, None]
    np.testing.assert_allclose(got * same_sign, wxyz, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(got), rotations.as_matrix(), atol=1e-13)
    # Shepperd's sign: the largest component comes out positive.
    largest = np.abs(got).argmax(axis=1)
    assert (got[np.arange(len(got)), largest] > 0).all()


def test_quaternion_to_matrix_normalizes_first():
    xyzw = REFERENCE.as_quat()
    wxyz = np.column_stack([xyzw[:, 3], xyzw[:, :3]]) * RNG.uniform(0.5, 2.0, (500, 1))
    np.testing.assert_allclose(quaternion_to_matrix(wxyz), REFERENCE.as_matrix(), atol=1e-13)


def test_rotation_angle_matches_scipy_and_ignores_scale():
    other = Rotation.random(500, random_state=12)
    expected = np.degrees((REFERENCE.inv() * other).magnitude())
    scaled = other.as_matrix() * RNG.uniform(0.5, 2.0, (500, 1, 3))
    got = rotation_angle(REFERENCE.as_matrix(), scaled)
    np.testing.assert_allclose(got, expected, atol=1e-6)


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_continuous_euler_is_each_frame_nearest_the_one_before(order):
    """The vectorized sequence equals its definition run frame after frame:
    each frame the solution nearest the previous one, through gimbal lock and
    steps of over a quarter turn."""
    from spacewarp_addon.kernel.rotation import euler_sequence, euler_to_matrix, matrix_to_euler

    rng = np.random.default_rng(11)
    frames, controls = 200, 6
    scales = np.array([0.05, 0.3, 1.5])[rng.integers(0, 3, controls)]
    angles = np.cumsum(rng.normal(size=(frames, controls, 3)) * scales[:, None], axis=0)
    rotations = euler_to_matrix(angles.reshape(-1, 3), order).reshape(frames, controls, 3, 3)
    start = angles[0] + rng.normal(scale=0.5, size=(controls, 3))
    expected = np.empty_like(angles)
    reference = start
    for frame in range(frames):
        reference = expected[frame] = matrix_to_euler(rotations[frame], order, reference)
    np.testing.assert_allclose(euler_sequence(rotations, order, start), expected, atol=1e-12)


@pytest.mark.parametrize("count", [2, 500])
def test_affine_inverse_matches_lapack(count):
    """Both paths (LAPACK for up to 4 matrices, the closed form for more) invert
    skewed, scaled and mirrored affine matrices, any leading shape."""
    from spacewarp_addon.kernel.rotation import affine_inverse

    m = np.zeros((count, 2, 4, 4))
    m[..., :3, :3] = RNG.normal(size=(count, 2, 3, 3))
    m[..., :3, 3] = RNG.normal(size=(count, 2, 3)) * 10
    m[..., 3, 3] = 1.0
    got = affine_inverse(m)
    assert got.shape == m.shape
    np.testing.assert_allclose(got @ m, np.broadcast_to(np.eye(4), m.shape), atol=1e-9)
    np.testing.assert_allclose(got, np.linalg.inv(m), rtol=1e-9, atol=1e-9)
