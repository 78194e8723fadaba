"""Analytic two-bone IK for legs (hip-knee-ankle), vectorized over frames, and
the least lowering of a root that brings out-of-reach targets within reach.

Shapes: points (F, 3) world space; rotations (F, 3, 3); lengths in world units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A leg is never solved straighter than this share of its full length: a
#: straight knee has no bending plane, and the last fraction of a percent of
#: reach costs a visible snap.
MAX_STRETCH = 0.9995
#: Out of contacts, targets this share of the leg's length short of its reach
#: and beyond are approached softly (soft IK): the knee straightens smoothly
#: instead of snapping straight when a target runs away.
SOFT_SHARE = 0.02


def soft_distance(distance: np.ndarray, reach: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(F,) distances past ``start`` (F,) eased towards ``reach`` (F,), which they
    approach but never pass (value and slope continuous at ``start``)."""
    zone = np.maximum(reach - start, 1e-12)
    excess = np.maximum(distance - start, 0.0)
    eased = reach - zone * np.exp(-excess / zone)
    return np.where(distance > start, eased, distance)


#: Out of contacts, the knee's angle changes from one frame to the next by at
#: most this many degrees more than the source knee's does: near a straight
#: leg a tiny change of the target's distance turns the knee a lot.
KNEE_STEP = 4.0


def knee_angles(
    distance: np.ndarray, upper: np.ndarray | float, lower: np.ndarray | float
) -> np.ndarray:
    """(F,) knee angles (degrees, 180 straight) of a two-bone chain whose end is
    ``distance`` (F,) from its root."""
    cos = (upper * upper + lower * lower - distance * distance) / (2.0 * upper * lower)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def limited_straightening(angles: np.ndarray, steps: np.ndarray, pinned: np.ndarray) -> np.ndarray:
    """(F,) ``angles`` (degrees) bent no less than needed for no frame-to-frame
    change to exceed ``steps`` (F - 1,) (degrees), frames ``pinned`` (F,) kept
    as they are: a knee that would snap straight (or out of straight) in one
    frame bends over the frames around it instead. Never above ``angles``."""
    count = len(angles)
    if count < 2:
        return angles.copy()
    pins = pinned.copy()
    pins[0] = True  # every run of free frames starts at a frame kept as it is

    def forward(values: np.ndarray, allowed: np.ndarray, starts: np.ndarray):
        # y[t] = min(values[t], y[t-1] + allowed[t-1]), restarted at each pin:
        # a cumulative minimum of values - cumulated steps, within each run.
        total = np.concatenate([[0.0], np.cumsum(allowed)])
        run = np.cumsum(starts)
        big = 2.0 * (total[-1] + 360.0)
        shifted = np.minimum.accumulate(values - total - run * big)
        return np.where(starts, values, shifted + run * big + total)

    ahead = forward(angles, steps, pins)
    back_pins = pins.copy()
    back_pins[-1] = True
    behind = forward(ahead[::-1], steps[::-1], back_pins[::-1])[::-1]
    return np.where(pinned, angles, np.minimum(ahead, behind))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F, 3) cross products of rows ``a`` and ``b`` (F, 3): ``np.cross``'s own
    products and differences (the same bits), without its axis shuffling."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _unit(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors / np.where(norm > 1e-12, norm, 1.0), norm[..., 0]


def two_bone_ik(
    root: np.ndarray,
    target: np.ndarray,
    pole: np.ndarray,
    upper: np.ndarray | float,
    lower: np.ndarray | float,
    longest: np.ndarray | None = None,
    soft: np.ndarray | None = None,
    knee_limit: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Knee and end positions (F, 3) of a two-bone chain from ``root`` (F, 3)
    reaching for ``target`` (F, 3), bending in the plane through root, target
    and ``pole`` (F, 3), towards the pole; and (F,) whether the target was
    within reach (when not, the end is as close as the chain allows, on the
    line to the target). Bone lengths ``upper`` and ``lower`` (lengths or (F,))
    are kept exactly.
    ``longest`` (F,) may give the reach per frame (default ``MAX_STRETCH`` of
    the chain's length); ``soft`` (F,) the distance per frame from which a
    target is approached softly (``soft_distance``; default none);
    ``knee_limit`` (steps (F - 1,) degrees, pinned (F,)) limits how fast the
    knee turns (``limited_straightening``), the end then short of the target.
    """
    axis, distance = _unit(target - root)
    longest = (upper + lower) * MAX_STRETCH if longest is None else longest
    shortest = np.abs(upper - lower) * (2.0 - MAX_STRETCH)
    reached = (distance <= longest * (1.0 + 1e-9)) & (distance >= shortest)
    if soft is not None:
        distance = soft_distance(distance, longest, np.minimum(soft, longest))
    d = np.clip(distance, shortest, longest)
    if knee_limit is not None:
        steps, pinned = knee_limit
        angles = knee_angles(d, upper, lower)
        limited = limited_straightening(angles, steps, pinned)
        bent = limited < angles
        cos = np.cos(np.radians(limited))
        shorter = np.sqrt(np.maximum(upper * upper + lower * lower - 2 * upper * lower * cos, 0))
        d = np.where(bent, np.clip(shorter, shortest, longest), d)
    # Law of cosines: the knee's distance along the axis and off it.
    along = (upper * upper - lower * lower + d * d) / (2.0 * d)
    off = np.sqrt(np.maximum(upper * upper - along * along, 0.0))
    bend = pole - root
    bend = bend - np.einsum("ij,ij->i", bend, axis)[:, None] * axis
    bend, size = _unit(bend)
    # A pole on the line gives no plane: any direction square to the axis.
    plane = size > 1e-9
    if not plane.all():
        side = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        bend = np.where(plane[:, None], bend, _unit(_cross(axis, side))[0])
    knee = root + along[:, None] * axis + off[:, None] * bend
    end = root + d[:, None] * axis
    return knee, end, reached


def minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F, 3, 3) the smallest rotations taking directions ``a`` (F, 3) to ``b``."""
    a, _ = _unit(a)
    b, _ = _unit(b)
    axis = _cross(a, b)
    cos = np.einsum("ij,ij->i", a, b)
    # Rodrigues with k = axis (|k| = sin): R = I + [k] + [k]^2 / (1 + cos).
    k = np.zeros((len(a), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    factor = 1.0 / np.maximum(1.0 + cos, 1e-12)
    rotation = np.eye(3) + k + (k @ k) * factor[:, None, None]
    opposite = cos < -1.0 + 1e-9
    if opposite.any():  # half a turn about any axis square to a
        side = np.cross(a[opposite], [1.0, 0, 0])
        side = np.where(np.linalg.norm(side, axis=1, keepdims=True) < 1e-6, [[0, 1.0, 0]], side)
        side, _ = _unit(side)
        rotation[opposite] = 2.0 * side[:, :, None] * side[:, None, :] - np.eye(3)
    return rotation


def needed_lowering(
    root: np.ndarray, target: np.ndarray, reach: np.ndarray | float, up: np.ndarray
) -> np.ndarray:
    """(F,) how far ``root`` (F, 3) must move down (against unit ``up``) for
    ``target`` (F, 3) to be within ``reach`` (a length or (F,)); 0 where it is. Where no lowering
    reaches (the target too far sideways), the lowering that comes closest."""
    d = target - root
    along = d @ up  # negative: the target below the root
    square = np.einsum("ij,ij->i", d, d)
    # |d + s up|^2 = reach^2, smallest s >= 0: s = -along - sqrt(along^2 - |d|^2 + reach^2).
    discriminant = along * along - square + reach * reach
    lowering = -along - np.sqrt(np.maximum(discriminant, 0.0))
    lowering = np.where(discriminant < 0, np.maximum(-along, 0.0), lowering)
    # Round-off of a target at the edge of its reach asks for nothing.
    within = square <= (reach * (1.0 + 1e-9)) ** 2
    return np.where(within, 0.0, np.maximum(lowering, 0.0))


def smooth_lowering(lowering: np.ndarray, radius: int) -> np.ndarray:
    """(F,) a smooth curve at or above ``lowering`` (F,) everywhere, 0 wherever
    no frame within twice ``radius`` frames needs any: the running maximum over
    +-radius frames, then a Hann window of the same radius (a weighted mean over
    frames where the maximum is at least the frame's own need)."""
    count = len(lowering)
    if radius < 1 or count == 0 or not (lowering > 0).any():
        return lowering.copy()
    padded = np.pad(lowering, radius, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * radius + 1)
    dilated = windows.max(axis=1)
    window = np.hanning(2 * radius + 3)[1:-1]
    window /= window.sum()
    smooth = np.convolve(np.pad(dilated, radius, mode="edge"), window, mode="valid")
    return np.maximum(smooth, lowering)


def leg_reach(
    hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bone lengths (F,) of a leg from its source joints (F, 3) (constant but
    for round-off: taken per frame so that the source pose is solved back
    exactly), and (F,) its reach: ``MAX_STRETCH`` of its length, or as straight
    as the source leg is where it is straighter (a source pose is never bent)."""
    upper = np.linalg.norm(knee - hip, axis=1)
    lower = np.linalg.norm(ankle - knee, axis=1)
    source = np.linalg.norm(ankle - hip, axis=1)
    return upper, lower, np.maximum((upper + lower) * MAX_STRETCH, source)


@dataclass(frozen=True)
class SourceLeg:
    """What every solve of a source leg starts from: its bone lengths and reach
    (F,) (``leg_reach``), its length hip to ankle (F,) and how far its knee
    may turn from frame to frame (F - 1,) (``knee_steps``)."""

    upper: np.ndarray
    lower: np.ndarray
    reach: np.ndarray
    source: np.ndarray
    steps: np.ndarray

    @classmethod
    def of(cls, hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray) -> SourceLeg:
        """From the source joints (F, 3)."""
        upper, lower, reach = leg_reach(hip, knee, ankle)
        source = np.linalg.norm(ankle - hip, axis=1)
        return cls(upper, lower, reach, source, knee_steps(source, upper, lower))


def solve_leg(
    thigh: np.ndarray,
    shin: np.ndarray,
    ankle: np.ndarray,
    carry: np.ndarray,
    target: np.ndarray,
    pole: np.ndarray,
    softness: float | None = None,
    leg: SourceLeg | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A leg solved for a new ankle position.

    ``thigh`` and ``shin`` (F, 4, 4) are the source world matrices of the upper
    and lower leg bones (heads at hip and knee), ``ankle`` (F, 3) the source
    ankle; ``carry`` (F, 4, 4) moves the source hip to its new place (the new
    root matrix times the inverse of the source one: the leg as it would hang,
    unchanged, from the new root); ``target`` (F, 3) is the new ankle and
    ``pole`` (F, 3) a point the knee bends towards. Returns the new thigh and
    shin world matrices (F, 4, 4) (each the carried one turned the least about
    its head), the ankle they reach (F, 3) and (F,) whether the target was in
    reach. ``softness`` (F,) in [0, 1] eases targets near the end of the reach
    (soft IK over the last ``SOFT_SHARE`` of it, never short of where the
    source leg itself reaches), fully at 1. ``leg`` may give the source leg's
    ``SourceLeg``, worked out before (a leg solved again, another pass).
    """
    leg = SourceLeg.of(thigh[:, :3, 3], shin[:, :3, 3], ankle) if leg is None else leg
    upper, lower, reach = leg.upper, leg.lower, leg.reach
    soft = limit = None
    if softness is not None and np.any(softness > 0):
        soft = soft_start(upper, lower, reach, leg.source, softness)
        limit = (leg.steps, softness <= 0)
    carried_thigh, carried_shin = carry @ thigh, carry @ shin
    hip, carried_knee = carried_thigh[:, :3, 3], carried_shin[:, :3, 3]
    carried_ankle = (carry[:, :3, :3] @ ankle[:, :, None])[..., 0] + carry[:, :3, 3]
    knee, end, reached = two_bone_ik(hip, target, pole, upper, lower, reach, soft, limit)
    turn_thigh = minimal_rotation(carried_knee - hip, knee - hip)
    new_thigh = carried_thigh.copy()
    new_thigh[:, :3, :3] = turn_thigh @ carried_thigh[:, :3, :3]
    shin_direction = (turn_thigh @ (carried_ankle - carried_knee)[:, :, None])[..., 0]
    turn_shin = minimal_rotation(shin_direction, end - knee) @ turn_thigh
    new_shin = carried_shin.copy()
    new_shin[:, :3, :3] = turn_shin @ carried_shin[:, :3, :3]
    new_shin[:, :3, 3] = knee
    return new_thigh, new_shin, end, reached


def soft_start(
    upper: np.ndarray | float,
    lower: np.ndarray | float,
    reach: np.ndarray | float,
    source: np.ndarray,
    softness: float | None,
) -> np.ndarray:
    """(F,) the distance from which a target is approached softly, for
    ``softness`` (F,) in [0, 1]: the reach (F,) at 0 (hard), at 1 ``SOFT_SHARE``
    of the leg short of it, never short of the source leg's own distance (F,)."""
    start = np.maximum(reach - SOFT_SHARE * (upper + lower), source)
    return reach + np.clip(softness, 0.0, 1.0) * (start - reach)


def knee_steps(
    source: np.ndarray, upper: np.ndarray | float, lower: np.ndarray | float
) -> np.ndarray:
    """(F - 1,) how many degrees a solved knee may turn from one frame to the
    next: the source knee's own turn (its leg ``source`` (F,) long, hip to
    ankle) and ``KNEE_STEP``."""
    return np.abs(np.diff(knee_angles(source, upper, lower))) + KNEE_STEP


@dataclass(frozen=True)
class PlantedLeg:
    """A leg hanging from a root that may be lowered: its hip where the root's
    warp puts it and its foot's target (F, 3); its bone lengths and reach (F,)
    (``leg_reach``); the foot's holding weight (F,) in [0, 1] (1 on the ground,
    where the foot must reach); from the source leg, the distance (F,) from
    which ``solve_leg`` approaches a target softly (``soft_start``, at the
    reach on the ground) and how far its knee may turn (F - 1,) (``knee_steps``)."""

    hip: np.ndarray
    target: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    reach: np.ndarray
    weight: np.ndarray
    soft: np.ndarray
    steps: np.ndarray

    @classmethod
    def of(
        cls,
        hip: np.ndarray,
        knee: np.ndarray,
        ankle: np.ndarray,
        carried_hip: np.ndarray,
        target: np.ndarray,
        weight: np.ndarray | float,
        leg: str | None = None,
    ) -> PlantedLeg:
        """From the source joints (F, 3) (or their ``SourceLeg`` ``leg``, worked
        out before), the hip as carried by the root's warp and the target
        (F, 3), and the holding weight (F,)."""
        leg = SourceLeg.of(hip, knee, ankle) if leg is None else leg
        upper, lower, reach = leg.upper, leg.lower, leg.reach
        soft = np.minimum(soft_start(upper, lower, reach, leg.source, 1.0 - weight), reach)
        return cls(carried_hip, target, upper, lower, reach, weight, soft, leg.steps)

    def knee(self, lowering: np.ndarray, up: np.ndarray) -> np.ndarray:
        """(F,) the knee's angle (degrees) as ``solve_leg`` bends it with the
        root lowered by ``lowering`` (F,) against unit ``up`` (3,), before it
        limits the knee's turn."""
        hip = self.hip - lowering[:, None] * up
        distance = np.linalg.norm(self.target - hip, axis=1)
        soft = soft_distance(distance, self.reach, self.soft)
        distance = np.where(self.weight >= 1.0, distance, soft)
        shortest = np.abs(self.upper - self.lower) * (2.0 - MAX_STRETCH)
        return knee_angles(np.clip(distance, shortest, self.reach), self.upper, self.lower)


#: Rounds of extra lowering for knees that would turn too fast on the ground
#: (the first half eased over ``KNEE_RADIUS`` frames, the rest exact).
KNEE_PASSES = 4
#: Frames over which an extra lowering for a knee eases in and out.
KNEE_RADIUS = 2


def root_lowering(legs: list[PlantedLeg], up: np.ndarray, limit: float, radius: int) -> np.ndarray:
    """(F,) how far to lower the root (against unit ``up``, at most ``limit``) so
    that its legs reach their feet on the ground, eased in and out over
    ``radius`` frames (``smooth_lowering``), and lowered a little more where a
    knee on the ground would then turn faster than the source's and
    ``KNEE_STEP`` (a leg near straight bends a lot for a little lowering)."""
    count = len(legs[0].hip) if legs else 0
    need = np.zeros(count)
    for leg in legs:
        need = np.maximum(need, needed_lowering(leg.hip, leg.target, leg.reach, up) * leg.weight)
    lowering = smooth_lowering(np.minimum(need, limit), radius)
    if not lowering.any():
        return lowering
    # Eased rounds first (a lowering eased in bends the knees beside it a little
    # more: the next round sees to them), then exact ones for what is left.
    for round_ in range(KNEE_PASSES):
        extra = np.zeros(count)
        for leg in legs:
            extra = np.maximum(extra, _knee_lowering(leg, lowering, up))
        if not (extra > 0).any():
            break
        radius = KNEE_RADIUS if round_ < KNEE_PASSES // 2 else 0
        lowering = np.minimum(lowering + smooth_lowering(extra, radius), limit)
    return lowering


def _knee_lowering(leg: PlantedLeg, lowering: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(F,) the further lowering that bends a leg's knee on the ground (weight
    1) enough for no frame-to-frame turn beyond ``knee_steps``, the root
    lowered by ``lowering`` (F,) already; frames off the ground kept (their
    solve limits the knee itself)."""
    angles = leg.knee(lowering, up)
    held = leg.weight >= 1.0
    steps = leg.steps
    touching = held[1:] | held[:-1]
    if not (np.abs(np.diff(angles))[touching] > steps[touching] + 1e-6).any():
        return np.zeros(len(angles))  # no knee on the ground turns too fast
    limited = limited_straightening(angles, steps, ~held)
    bend = held & (limited < angles - 1e-6)
    if not bend.any():
        return np.zeros(len(angles))
    cos = np.cos(np.radians(limited))
    wanted = np.sqrt(np.maximum(leg.upper**2 + leg.lower**2 - 2 * leg.upper * leg.lower * cos, 0))
    hip = leg.hip - lowering[:, None] * up
    return np.where(bend, needed_lowering(hip, leg.target, wanted, up), 0.0)
