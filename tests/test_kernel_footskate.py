"""Foot-skate risks on synthetic motion with known answers."""

import numpy as np

from spacewarp_addon.kernel import Lattice, warp_matrices
from spacewarp_addon.kernel.footskate import (
    plants,
    reach_ratio,
    reach_severity,
    slide_severity,
    slide_speed,
)
from spacewarp_addon.kernel.overlay import BEYOND, OK, WARNING


def _walk(frames=120, speed=0.02):
    """A root moving along X, and a foot planted while the root passes over it."""
    t = np.arange(frames)
    root = np.column_stack([speed * t, np.zeros(frames), np.full(frames, 1.0)])
    foot = np.zeros((frames, 3))
    stride = 30
    for f in t:
        cycle, phase = divmod(f, stride)
        plant_x = cycle * stride * speed + stride * speed / 2
        if phase < 20:  # planted
            foot[f] = [plant_x, 0.1, 0.0]
        else:  # swinging to the next plant
            w = (phase - 20) / 10
            foot[f] = [plant_x + w * stride * speed, 0.1, 0.1 * np.sin(np.pi * w)]
    return root, foot


def test_plants_are_found_on_the_source():
    _, foot = _walk()
    planted = plants(foot, speed=0.005, height=0.05)
    assert planted[:20].all() and not planted[22:29].any()
    assert abs(planted.mean() - 20 / 30) < 0.1


def test_plants_shorter_than_min_frames_are_dropped():
    # Low where the pattern says so, lifted by 1 elsewhere. A frame moves by its
    # step from the previous frame (frame 0: to the next), so the first low frame
    # after a lifted one still moves: still runs are frames 0-1, 4-7 and 13-14.
    low = np.array([1, 1, 0, 1, 1, 1, 1, 1, 0, 1, 0, 0, 1, 1, 1], dtype=bool)
    foot = np.zeros((len(low), 3))
    foot[:, 2] = np.where(low, 0.0, 1.0)
    expected = np.zeros(len(low), dtype=bool)
    expected[4:8] = True  # the only run of at least 3 frames
    np.testing.assert_array_equal(plants(foot, speed=0.5, height=0.5, min_frames=3), expected)
    expected[[0, 1, 13, 14]] = True  # with runs of 2 allowed, every still run
    np.testing.assert_array_equal(plants(foot, speed=0.5, height=0.5, min_frames=2), expected)


def test_a_stretched_root_makes_hanging_fk_feet_slide_at_stretch_minus_one():
    root, foot = _walk()
    frames = len(root)
    matrices = np.tile(np.eye(4), (frames, 1, 1))
    matrices[:, :3, 3] = root
    box = Lattice.from_box([1.2, 0, 0.5], [3.0, 1, 1], resolution=(2, 2, 2), interpolation="LINEAR")
    stretch = 1.3
    stretched = box.with_points(
        (box.rest_points - box.box_center) * [stretch, 1, 1] + box.box_center
    )
    warped_root = warp_matrices(stretched, matrices).matrices
    # The FK foot rides rigidly on the root's new transform.
    relative = np.linalg.inv(matrices) @ np.concatenate([foot, np.ones((frames, 1))], 1)[..., None]
    warped_foot = (warped_root @ relative)[:, :3, 0]
    planted = plants(foot, speed=0.005, height=0.05)
    speed = slide_speed(warped_foot, planted)
    expected = (stretch - 1) * 0.02  # the root's speed per frame
    np.testing.assert_allclose(np.median(speed[planted]), expected, rtol=0.05)
    severity = slide_severity(speed, allowed=0.001)
    assert (severity[planted] == BEYOND).all() and (severity[~planted] == OK).all()


def test_reach_of_an_ik_chain():
    root = np.zeros((3, 3))
    target = np.array([[0.0, 0, -0.9], [0, 0, -0.98], [0, 0, -1.1]])
    ratio = reach_ratio(root, target, length=1.0)
    np.testing.assert_allclose(ratio, [0.9, 0.98, 1.1])
    np.testing.assert_array_equal(reach_severity(ratio), [OK, WARNING, BEYOND])
