"""The root lowering of planted legs and the knee: a leg near straight bends
a lot for a little lowering, so a lowering eased over frames must not jump
the knee where the foot is held (pure NumPy)."""

import numpy as np
from bone_frames import bone_matrices

from spacewarp_addon.kernel.contacts import holding
from spacewarp_addon.kernel.limb_ik import (
    KNEE_STEP,
    PlantedLeg,
    knee_angles,
    knee_steps,
    needed_lowering,
    root_lowering,
    smooth_lowering,
    solve_leg,
    two_bone_ik,
)

UP = np.array([0.0, 0.0, 1.0])


def _stiff_stance(count=40, contact=(5, 34), stretch=1.25, straight=0.999, half=0.6):
    """A stiff leg (knee about 175 degrees, thigh and shin 0.5 long) vaulting
    over a foot planted at the origin, the hip from ``half`` behind it to
    ``half`` ahead, carried ``stretch`` times as far along x by a warp: source
    hip, knee, ankle and the carried hip (F, 3), the holding weight (F,) of
    the contact (frame indices)."""
    t = np.linspace(-half, half, count)
    hip = np.stack([t, 0 * t, np.sqrt(straight**2 - t**2)], axis=1)
    ankle = np.zeros((count, 3))
    knee, _, reached = two_bone_ik(hip, ankle, hip + [1.0, 0, 0], 0.5, 0.5)
    assert reached.all()
    carried = hip * [stretch, 1.0, 1.0]
    weight, _ = holding(count, np.array([contact]), 4)
    return hip, knee, ankle, carried, weight


def _solved_knees(hip, knee, ankle, carried, weight, lowering):
    """(F,) knee angles (degrees) of the leg solved for its foot from the
    carried hip lowered by ``lowering`` (F,), and the ankle it reaches (F, 3)."""
    carry = np.tile(np.eye(4), (len(hip), 1, 1))
    carry[:, :3, 3] = carried - hip - lowering[:, None] * UP
    thigh, shin = bone_matrices(hip, knee), bone_matrices(knee, ankle)
    _, new_shin, end, _ = solve_leg(
        thigh, shin, ankle, carry, ankle, knee + [0.2, 0, 0], 1 - weight
    )
    hips = carried - lowering[:, None] * UP
    a, b = hips - new_shin[:, :3, 3], end - new_shin[:, :3, 3]
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1))), end


def test_a_lowered_root_never_jumps_a_near_straight_knee_on_the_ground():
    hip, knee, ankle, carried, weight = _stiff_stance()
    leg = PlantedLeg.of(hip, knee, ankle, carried, ankle, weight)
    source = knee_angles(np.linalg.norm(ankle - hip, axis=1), leg.upper, leg.lower)
    allowed = leg.steps
    np.testing.assert_allclose(allowed, np.abs(np.diff(source)) + KNEE_STEP)
    np.testing.assert_allclose(allowed, knee_steps(np.linalg.norm(ankle - hip, axis=1), 0.5, 0.5))
    # The least lowering that reaches, eased in and out: tight (the leg
    # straight) where the need peaks, looser beside it, where the knee bends
    # by far more than the source's in one frame. What the test guards.
    need = needed_lowering(carried, ankle, leg.reach, UP) * weight
    eased = smooth_lowering(np.minimum(need, 0.1), 6)
    eased_knees, _ = _solved_knees(hip, knee, ankle, carried, weight, eased)
    assert (np.abs(np.diff(eased_knees)) - allowed).max() > 2.0
    # The root lowered for the knee too: no turn beyond the allowed anywhere,
    # the foot on its target all through the contact.
    lowering = root_lowering([leg], UP, 0.1, 6)
    knees, end = _solved_knees(hip, knee, ankle, carried, weight, lowering)
    assert (np.abs(np.diff(knees)) - allowed).max() <= 1e-6
    held = weight >= 1.0
    np.testing.assert_allclose(end[held], ankle[held], atol=1e-9)
    # On the ground the knee is as the lowering bends it (off it, the solve limits it).
    np.testing.assert_allclose(knees[held], leg.knee(lowering, UP)[held], atol=1e-6)
    # At or above the least lowering, within the limit, and only a little more.
    assert (lowering >= eased - 1e-12).all() and lowering.max() <= 0.1
    assert lowering.max() <= eased.max() + 0.02  # 2% of the leg
    # Nothing needed, nothing lowered: a leg the warp leaves in reach.
    still = PlantedLeg.of(hip, knee, ankle, hip, ankle, weight)
    assert not root_lowering([still], UP, 0.1, 6).any()


def test_the_extra_lowering_of_one_leg_keeps_the_other_knee_continuous():
    """Two stiff legs of one root planted in turn (a step, double support in
    between), the lowering shared, the warp a 1.25x stretch along x: every
    knee on the ground turns no faster than allowed, though the lowering one
    leg asks for bends the other."""
    count, stretch = 70, np.array([1.25, 1.0, 1.0])
    x = np.linspace(-0.5, 1.1, count)
    frames = np.arange(count)
    feet = {(3, 39): 0.0, (30, 66): 0.6}  # contact (frame indices) -> where the foot stands
    stance = [(frames >= a) & (frames <= b) for a, b in feet]
    reach = [np.sqrt(np.maximum(0.999**2 - (x - at) ** 2, 0)) for at in feet.values()]
    z = np.min([np.where(on, r, np.inf) for on, r in zip(stance, reach, strict=True)], axis=0)
    hip = np.stack([x, 0 * x, np.where(np.isfinite(z), z, 0.86)], axis=1)  # else in the air
    legs = []
    for ((a, b), at), on in zip(feet.items(), stance, strict=True):
        ankle = np.where(on[:, None], [at, 0.0, 0.0], hip - [0.0, 0.0, 0.8])  # swinging below
        knee, _, reached = two_bone_ik(hip, ankle, hip + [1.0, 0, 0], 0.5, 0.5)
        assert reached.all()
        weight, _ = holding(count, np.array([[a, b]]), 4)
        legs.append(PlantedLeg.of(hip, knee, ankle, hip * stretch, ankle * stretch, weight))
    lowering = root_lowering(legs, UP, 0.2, 6)
    assert lowering.max() > 0
    for leg in legs:
        steps = np.abs(np.diff(leg.knee(lowering, UP)))
        held = (leg.weight[1:] >= 1.0) & (leg.weight[:-1] >= 1.0)
        allowed = leg.steps
        assert (steps - allowed)[held].max() <= 1e-6
    # Eased only: some knee on the ground would jump (what the test guards).
    need = np.max([needed_lowering(g.hip, g.target, g.reach, UP) * g.weight for g in legs], axis=0)
    eased = smooth_lowering(np.minimum(need, 0.2), 6)
    worst = max(
        (np.abs(np.diff(g.knee(eased, UP))) - g.steps)[
            (g.weight[1:] >= 1.0) & (g.weight[:-1] >= 1.0)
        ].max()
        for g in legs
    )
    assert worst > 1.0, worst
