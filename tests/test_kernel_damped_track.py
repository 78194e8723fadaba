"""Damped Track and Copy Location as Blender computes them (constraint.cc's
``damptrack_do_transform``, ``loclike_evaluate``), in NumPy over frames."""

import numpy as np

from spacewarp_addon.kernel.constraints import TRACK_AXES, copy_location, damped_track


def _owners(rng, frames=50):
    out = np.tile(np.eye(4), (frames, 1, 1))
    rotation, _ = np.linalg.qr(rng.normal(size=(frames, 3, 3)))
    rotation *= np.sign(np.linalg.det(rotation))[:, None, None]
    out[:, :3, :3] = rotation * rng.uniform(0.5, 2.0, size=(frames, 1, 3))
    out[:, :3, 3] = rng.normal(size=(frames, 3))
    return out


def test_damped_track_points_its_axis_at_the_target_by_the_smallest_turn():
    rng = np.random.default_rng(0)
    owner = _owners(rng)
    target = rng.normal(size=(len(owner), 3)) * 3
    for track, axis in enumerate(TRACK_AXES):
        out = damped_track(owner, target, track)
        np.testing.assert_array_equal(out[:, :3, 3], owner[:, :3, 3])  # about its head
        pointing = out[:, :3, :3] @ axis
        towards = target - owner[:, :3, 3]
        cos = np.einsum("fi,fi->f", pointing, towards)
        cos /= np.linalg.norm(pointing, axis=1) * np.linalg.norm(towards, axis=1)
        np.testing.assert_allclose(cos, 1.0, atol=1e-12)
        # A rotation on the left: axis lengths kept, and it turns about the
        # normal of the old axis and the target direction (the smallest turn).
        turn = out[:, :3, :3] @ np.linalg.inv(owner[:, :3, :3])
        np.testing.assert_allclose(
            turn @ np.swapaxes(turn, 1, 2), np.tile(np.eye(3), (50, 1, 1)), atol=1e-12
        )
        before = owner[:, :3, :3] @ axis
        normal = np.cross(before, towards)
        np.testing.assert_allclose(np.einsum("fij,fj->fi", turn, normal), normal, atol=1e-9)


def test_damped_track_leaves_an_owner_at_its_target_or_pointing_at_it():
    owner = np.tile(np.eye(4), (2, 1, 1))
    target = np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    np.testing.assert_array_equal(damped_track(owner, target, 1), owner)


def test_damped_track_turns_half_round_about_the_next_axis_when_pointing_away():
    owner = np.tile(np.eye(4), (1, 1, 1))
    out = damped_track(owner, np.array([[0.0, -1.0, 0.0]]), 1)
    # Y turned to -Y about Y x Z (Z: Blender's next track axis), X: Z turns too.
    np.testing.assert_allclose(out[0, :3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def test_copy_location_takes_the_target_location_alone():
    rng = np.random.default_rng(1)
    owner, target = _owners(rng, 5), _owners(rng, 5)
    out = copy_location(owner, target)
    np.testing.assert_array_equal(out[:, :3, :3], owner[:, :3, :3])
    np.testing.assert_array_equal(out[:, :3, 3], target[:, :3, 3])
