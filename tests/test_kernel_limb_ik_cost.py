"""The leg solve's shortcuts give the same bits as the long way (pure NumPy):
cross products without ``np.cross``, a source leg's measures worked out once,
the no-plane fallback only where a pole lies on the line."""

import numpy as np

from spacewarp_addon.kernel.contacts import holding
from spacewarp_addon.kernel.limb_ik import (
    PlantedLeg,
    SourceLeg,
    _cross,
    knee_steps,
    leg_reach,
    solve_leg,
    two_bone_ik,
)


def test_cross_is_np_cross_bit_for_bit():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(500, 3)), rng.normal(size=(500, 3)) * 1e3
    assert _cross(a, b).tobytes() == np.cross(a, b).tobytes()
    side = np.broadcast_to([[0.0, 1.0, 0.0]], a.shape)
    assert _cross(a, side).tobytes() == np.cross(a, [[0.0, 1.0, 0.0]]).tobytes()


def _walking_leg(count=60):
    """Source thigh and shin world matrices (F, 4, 4) and ankle (F, 3) of a leg
    swinging under a hip moving along x, and a target ankle pulled forward."""
    t = np.linspace(0.0, 2.0 * np.pi, count)
    hip = np.stack([0.3 * t, 0 * t, 0.95 + 0.02 * np.sin(2 * t)], axis=1)
    ankle = np.stack([0.3 * t + 0.25 * np.sin(t), 0 * t, 0.08 + 0.05 * np.cos(t)], axis=1)
    knee, _, _ = two_bone_ik(hip, ankle, hip + [1.0, 0, 0], 0.5, 0.47)
    thigh, shin = np.tile(np.eye(4), (count, 1, 1)), np.tile(np.eye(4), (count, 1, 1))
    thigh[:, :3, 3], shin[:, :3, 3] = hip, knee
    return thigh, shin, ankle, ankle + [0.05, 0.0, 0.0]


def test_a_source_leg_worked_out_once_solves_the_same_bits():
    thigh, shin, ankle, target = _walking_leg()
    carry = np.tile(np.eye(4), (len(ankle), 1, 1))
    carry[:, 0, 3] = 0.04
    weight, _ = holding(len(ankle), np.array([[10, 25]]), 4)
    leg = SourceLeg.of(thigh[:, :3, 3], shin[:, :3, 3], ankle)
    upper, lower, reach = leg_reach(thigh[:, :3, 3], shin[:, :3, 3], ankle)
    assert np.array_equal(leg.upper, upper) and np.array_equal(leg.reach, reach)
    assert np.array_equal(leg.steps, knee_steps(leg.source, upper, lower))
    pole = shin[:, :3, 3] + [0.3, 0.0, 0.0]
    alone = solve_leg(thigh, shin, ankle, carry, target, pole, 1.0 - weight)
    shared = solve_leg(thigh, shin, ankle, carry, target, pole, 1.0 - weight, leg)
    for a, b in zip(alone, shared, strict=True):
        assert a.tobytes() == b.tobytes()
    hip = carry[:, :3, 3] + thigh[:, :3, 3]
    joints = (thigh[:, :3, 3], shin[:, :3, 3], ankle)
    one = PlantedLeg.of(*joints, hip, target, weight)
    other = PlantedLeg.of(*joints, hip, target, weight, leg)
    for name in ("upper", "lower", "reach", "soft", "steps"):
        assert getattr(one, name).tobytes() == getattr(other, name).tobytes()


def test_a_pole_on_the_line_still_bends_the_knee_square_to_it():
    count = 6
    root = np.zeros((count, 3))
    target = np.tile([0.0, 0.0, -0.8], (count, 1))
    pole = np.tile([1.0, 0.0, -0.4], (count, 1))
    pole[2:4] = [0.0, 0.0, -0.4]  # on the line root-target: no bending plane
    knee, end, reached = two_bone_ik(root, target, pole, 0.5, 0.5)
    assert reached.all() and np.allclose(end, target)
    assert np.allclose(np.linalg.norm(knee - root, axis=1), 0.5)
    assert np.allclose(np.linalg.norm(end - knee, axis=1), 0.5)
    assert (knee[[0, 1, 4, 5], 0] > 0.2).all()  # towards the pole
    sideways = knee[2:4] - [0.0, 0.0, -0.4]
    assert np.allclose(sideways[:, 2], 0.0) and (np.linalg.norm(sideways, axis=1) > 0.2).all()
