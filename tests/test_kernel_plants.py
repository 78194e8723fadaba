"""Kernel of keeping feet planted: contacts, the frozen warp, two-bone IK and
root lowering (pure NumPy)."""

import numpy as np
import pytest
from bone_frames import bone_matrices

from spacewarp_addon.kernel import Lattice
from spacewarp_addon.kernel.contacts import (
    ContactThresholds,
    blended,
    contact_weights,
    find_contacts,
    frozen_warp,
    holding,
    merged,
)
from spacewarp_addon.kernel.limb_ik import (
    leg_reach,
    minimal_rotation,
    needed_lowering,
    smooth_lowering,
    solve_leg,
    two_bone_ik,
)
from spacewarp_addon.kernel.warp import warp_matrices

UP = np.array([0.0, 0.0, 1.0])


def _steps(frames=240, step=60, stride=1.0, lift=0.3, noise=1e-4, seed=0):
    """A foot that stands still for half of every ``step`` frames and swings
    ``stride`` forward, ``lift`` high, in the other half."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)
    phase = (t % step) / step
    swing = np.clip((phase - 0.5) * 2, 0, 1)
    x = (t // step + swing) * stride
    z = lift * np.sin(np.pi * swing)
    positions = np.stack([x, np.zeros(frames), z], axis=1)
    return positions + rng.normal(scale=noise, size=positions.shape)


def test_contacts_are_the_still_low_runs_with_hysteresis_and_a_minimum_length():
    positions = _steps()
    contacts = find_contacts(positions, ContactThresholds(speed=0.01, height=0.05))
    # Four stance phases of 30 frames each (the swing's first and last frames are slow
    # and low too: hysteresis may take a frame or two of them).
    assert len(contacts) == 4
    starts = np.arange(4) * 60
    assert np.all(np.abs(contacts[:, 0] - starts) <= 2)
    assert np.all(np.abs(contacts[:, 1] - (starts + 30)) <= 3)
    # A blip shorter than the minimum is no contact; a frame of noise does not split one.
    positions[10, 0] += 0.02
    assert len(find_contacts(positions, ContactThresholds(0.01, 0.05, min_frames=4))) == 4


def test_heel_and_toe_contacts_merge_into_one_per_step():
    heel = np.array([[0, 10], [30, 40]])
    toe = np.array([[8, 15], [41, 50], [70, 72]])
    np.testing.assert_array_equal(merged(heel, toe), [[0, 15], [30, 50], [70, 72]])
    assert merged(np.zeros((0, 2), int)).shape == (0, 2)


def test_contact_weights_hold_inside_and_ease_out_smoothly():
    weights = contact_weights(40, np.array([[10, 20]]), blend=4)[0]
    assert np.all(weights[10:21] == 1.0)
    assert np.all(weights[:5] == 0.0) and np.all(weights[25:] == 0.0)
    assert np.all(np.diff(weights[5:11]) > 0) and np.all(np.diff(weights[20:26]) < 0)
    weight, anchor = holding(40, np.array([[10, 20]]), blend=4)
    assert np.all(anchor[weight > 0] == 15)


def _animated_lattices(frames, drift):
    """One lattice per frame, moved sideways by ``drift`` over the range."""
    rest = Lattice.from_box([0, 0, 0], [4, 4, 2], resolution=(3, 3, 3))
    out = []
    for i in range(frames):
        offsets = np.zeros(rest.points.shape)
        offsets[..., 1] = drift * i / (frames - 1)
        offsets[1, 1, 1, 0] = 0.3 * np.sin(i / 10)  # and a bulge that sways
        out.append(rest.with_displacements(offsets))
    return out


def _matrices(positions):
    m = np.tile(np.eye(4), (len(positions), 1, 1))
    m[:, :3, 3] = positions
    return m


def test_a_still_source_foot_stays_still_through_an_animated_lattice():
    positions = _steps(frames=120, noise=0.0) + [0.5, 0.0, 0.2]
    source = _matrices(positions)
    lattices = _animated_lattices(120, drift=0.4)
    warped = np.array(
        [warp_matrices(lat, source[i : i + 1]).matrices[0] for i, lat in enumerate(lattices)]
    )
    contacts = find_contacts(positions, ContactThresholds(0.01, 0.05))
    weight, anchor = holding(120, contacts)
    held = blended(warped, frozen_warp(lattices, source, anchor, weight), weight)
    inside = np.zeros(120, bool)
    for a, b in contacts:
        inside[a : b + 1] = True
    slide_before = np.linalg.norm(np.diff(warped[:, :3, 3], axis=0), axis=1)[
        inside[1:] & inside[:-1]
    ]
    slide_after = np.linalg.norm(np.diff(held[:, :3, 3], axis=0), axis=1)[inside[1:] & inside[:-1]]
    assert slide_before.mean() > 1e-3  # the lattice drags the foot
    assert slide_after.max() < 1e-12  # held: not at all
    # Out of the contacts' reach, the plain warp.
    free = weight == 0
    assert free.any()
    np.testing.assert_allclose(held[free], warped[free], atol=1e-15)
    # A still lattice leaves nothing to freeze.
    assert frozen_warp(lattices[:1], source, anchor, weight) is None


def test_blended_is_exact_at_its_ends_and_turns_the_short_way():
    rng = np.random.default_rng(4)
    free = _matrices(rng.normal(size=(5, 3)))
    held = _matrices(rng.normal(size=(5, 3)))
    held[:, :3, :3] = minimal_rotation(rng.normal(size=(5, 3)), rng.normal(size=(5, 3)))
    weights = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    out = blended(free, held, weights)
    np.testing.assert_array_equal(out[0], free[0])
    np.testing.assert_array_equal(out[-1], held[-1])
    for m in out:
        np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-12)


def test_two_bone_ik_reaches_keeps_lengths_and_bends_towards_the_pole():
    rng = np.random.default_rng(1)
    frames = 500
    root = rng.normal(size=(frames, 3))
    target = root + rng.normal(size=(frames, 3)) * 0.4
    pole = root + rng.normal(size=(frames, 3))
    knee, end, reached = two_bone_ik(root, target, pole, 0.5, 0.45)
    assert 0.5 < reached.mean() < 1.0
    np.testing.assert_allclose(np.linalg.norm(knee - root, axis=1), 0.5, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(end - knee, axis=1), 0.45, atol=1e-12)
    np.testing.assert_allclose(end[reached], target[reached], atol=1e-12)
    # Out of reach: as far as it goes, towards the target.
    far = ~reached & (np.linalg.norm(target - root, axis=1) > 0.95)
    direction = (target - root)[far] / np.linalg.norm(target - root, axis=1)[far, None]
    np.testing.assert_allclose((end - root)[far], direction * 0.95 * 0.9995, atol=1e-12)
    # In the pole's plane, on its side.
    normal = np.cross(target - root, pole - root)
    assert np.abs(np.einsum("ij,ij->i", normal, knee - root)).max() < 1e-12
    axis = (target - root) / np.linalg.norm(target - root, axis=1, keepdims=True)
    side = pole - root - np.einsum("ij,ij->i", pole - root, axis)[:, None] * axis
    assert (np.einsum("ij,ij->i", side, knee - root)[reached] > -1e-12).all()


def test_a_walking_leg_keeps_a_continuous_knee_and_solves_its_source_back():
    # A leg swinging: hip fixed, ankle along a smooth loop; the knee ahead (+x).
    t = np.linspace(0, 2 * np.pi, 200)
    hip = np.tile([0.0, 0.0, 1.0], (200, 1))
    ankle = np.stack([0.3 * np.sin(t), np.zeros(200), 0.25 + 0.1 * np.cos(t)], axis=1)
    pole = hip + [1.0, 0.0, -0.5]
    knee, _, reached = two_bone_ik(hip, ankle, pole, 0.45, 0.43)
    assert reached.all()
    jumps = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", *[
        (knee - hip)[1:] / 0.45, (knee - hip)[:-1] / 0.45]), -1, 1)))  # fmt: skip
    assert jumps.max() < 5.0
    # Never flipped: the knee stays in front of the hip-ankle line, where the pole is.
    line = ankle - hip
    square = np.stack([-line[:, 2], np.zeros(200), line[:, 0]], axis=1)  # in the xz plane
    square *= np.sign(square[:, :1] + 1e-12)  # pointing forward (+x)
    assert (np.einsum("ij,ij->i", knee - hip, square) > 0).all()
    # The leg's own bones solve back to themselves with no warp.
    thigh = bone_matrices(hip, knee)
    shin = bone_matrices(knee, ankle)
    carry = np.tile(np.eye(4), (200, 1, 1))
    new_thigh, new_shin, end, reached = solve_leg(thigh, shin, ankle, carry, ankle, knee)
    np.testing.assert_allclose(new_thigh, thigh, atol=1e-12)
    np.testing.assert_allclose(new_shin, shin, atol=1e-12)
    np.testing.assert_allclose(end, ankle, atol=1e-12)


def test_solve_leg_reaches_a_moved_ankle_keeping_bone_lengths():
    t = np.linspace(0, 1, 50)
    hip = np.tile([0.0, 0.0, 1.0], (50, 1))
    knee = hip + np.stack([0.1 + 0 * t, 0 * t, -0.44 + 0 * t], axis=1)
    ankle = knee + [-0.05, 0.0, -0.42]
    thigh, shin = bone_matrices(hip, knee), bone_matrices(knee, ankle)
    carry = np.tile(np.eye(4), (50, 1, 1))
    target = ankle + np.stack([0.2 * t, 0.05 * t, 0.1 * t], axis=1)
    new_thigh, new_shin, end, reached = solve_leg(
        thigh, shin, ankle, carry, target, knee + [0.2, 0, 0]
    )
    assert reached.all()
    np.testing.assert_allclose(end, target, atol=1e-12)
    upper, lower, _ = leg_reach(hip, knee, ankle)
    np.testing.assert_allclose(np.linalg.norm(new_shin[:, :3, 3] - hip, axis=1), upper, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(end - new_shin[:, :3, 3], axis=1), lower, atol=1e-12)
    # The bones stay rigid rotations of the source ones.
    for m in (new_thigh, new_shin):
        r = m[:, :3, :3]
        np.testing.assert_allclose(
            r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12
        )
    # The shin still points at the ankle it reaches.
    direction = (end - new_shin[:, :3, 3]) / lower[:, None]
    np.testing.assert_allclose(new_shin[:, :3, 1], direction, atol=1e-12)


def test_root_lowering_is_the_least_that_reaches_and_eases_in_and_out():
    root = np.tile([0.0, 0.0, 0.9], (100, 1))
    target = np.zeros((100, 3))
    target[:, 0] = np.where((np.arange(100) > 40) & (np.arange(100) < 60), 0.6, 0.2)
    reach = 0.98
    lowering = needed_lowering(root, target, reach, UP)
    assert (lowering[:41] == 0).all() and (lowering[60:] == 0).all()
    lowered = root - lowering[:, None] * UP
    distance = np.linalg.norm(target - lowered, axis=1)
    np.testing.assert_allclose(distance[41:60], reach, atol=1e-12)  # the least: exactly at reach
    smooth = smooth_lowering(lowering, radius=5)
    assert (smooth >= lowering - 1e-15).all()
    assert (smooth[:31] == 0).all() and (smooth[70:] == 0).all()  # only near where it is needed
    # No step: the largest change per frame well under the jump the raw need has.
    assert np.abs(np.diff(smooth)).max() < 0.35 * np.abs(np.diff(lowering)).max()
    # Nothing needed, nothing lowered.
    assert not smooth_lowering(np.zeros(10), 5).any()


@pytest.mark.parametrize("seed", [0, 1])
def test_minimal_rotation_turns_one_direction_onto_another(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(100, 3)), rng.normal(size=(100, 3))
    b[0] = -a[0]  # half a turn
    r = minimal_rotation(a, b)
    unit = lambda v: v / np.linalg.norm(v, axis=1, keepdims=True)  # noqa: E731
    np.testing.assert_allclose((r @ unit(a)[..., None])[..., 0], unit(b), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    # The least turn leaves the axis square to both directions where it is.
    axis = unit(np.cross(a[1:], b[1:]))
    np.testing.assert_allclose((r[1:] @ axis[..., None])[..., 0], axis, atol=1e-12)


def test_soft_distance_eases_into_the_reach_without_a_kink():
    from spacewarp_addon.kernel.limb_ik import soft_distance

    d = np.linspace(0.5, 1.5, 2001)
    reach, start = np.full_like(d, 1.0), np.full_like(d, 0.98)
    eased = soft_distance(d, reach, start)
    np.testing.assert_array_equal(eased[d <= 0.98], d[d <= 0.98])  # untouched below
    assert (eased < 1.0).all() and (np.diff(eased) > 0).all()  # never past, still rising
    slope = np.diff(eased) / np.diff(d)
    assert np.abs(np.diff(slope)).max() < 0.05  # value and slope continuous (a clip jumps by 1)


def _knee_angles(hip, knee, ankle):
    a, b = hip - knee, ankle - knee
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_a_kick_carried_beyond_the_reach_turns_the_knee_no_faster_than_the_source():
    """A kicking leg whose warped target leaps from a bent knee to beyond the
    reach in two frames (a stretch carrying the foot away): the knee turns
    at most KNEE_STEP degrees a frame more than the source's, never straighter
    than the target asks; frames on the ground (softness 0) are solved as before."""
    from spacewarp_addon.kernel.limb_ik import KNEE_STEP, limited_straightening

    count = 40
    t = np.arange(count) / (count - 1)
    hip = np.tile([0.0, 0.0, 1.0], (count, 1))
    bend = 0.6 + 0.3 * t  # the source knee opens slowly
    knee = hip + np.stack([0.45 * np.sin(bend / 2), 0 * t, -0.45 * np.cos(bend / 2)], axis=1)
    ankle = knee + np.stack([-0.43 * np.sin(bend / 2), 0 * t, -0.43 * np.cos(bend / 2)], axis=1)
    thigh, shin = bone_matrices(hip, knee), bone_matrices(knee, ankle)
    carry = np.tile(np.eye(4), (count, 1, 1))
    target = ankle.copy()
    target[20:, 2] -= 0.2  # the warp carries the foot beyond the reach at once
    softness = np.ones(count)
    softness[:5] = 0.0  # on the ground
    free = solve_leg(thigh, shin, ankle, carry, target, knee + [0.2, 0, 0], softness)
    source = _knee_angles(hip, knee, ankle)
    got = _knee_angles(hip, free[1][:, :3, 3], free[2])
    beyond = np.abs(np.diff(got)) - np.abs(np.diff(source))
    assert beyond.max() <= KNEE_STEP + 1e-6, beyond.max()
    np.testing.assert_allclose(free[2][:5], target[:5], atol=1e-12)  # the planted frames reach
    upper, lower, _ = leg_reach(hip, knee, ankle)
    np.testing.assert_allclose(np.linalg.norm(free[1][:, :3, 3] - hip, axis=1), upper, atol=1e-12)
    # Without the limit the same knee snaps: the test could fail.
    unlimited = two_bone_ik(hip, target, knee + [0.2, 0, 0], upper, lower)
    assert (np.abs(np.diff(_knee_angles(hip, unlimited[0], unlimited[1]))) > 20).any()
    # The limiter only bends, and keeps pinned frames exactly.
    angles = np.array([100.0, 100, 100, 140, 140, 140, 100, 100])
    pinned = np.zeros(8, bool)
    pinned[4] = True
    out = limited_straightening(angles, np.full(7, 10.0), pinned)
    assert (out <= angles).all() and out[4] == 140.0
    steps = np.abs(np.diff(out))
    assert steps[[0, 1, 5, 6]].max() <= 10.0
