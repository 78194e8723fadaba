"""Foot contacts: found in a source motion, and held still through a warp.

The usual footskate-cleanup recipe (Kovar, Schreiner and Gleicher 2002): an end
effector is in contact where it is slow and low, with hysteresis (a contact
starts under the thresholds and lasts while under looser ones) and a minimum
duration. During a contact the lattice's animation is frozen at one anchor
(the contact's middle frame), blended in and out over a few frames: a still
source foot stays still through an animated lattice, as it does through a still
one, and a still lattice's own warp is left exactly as it is.

Shapes: positions (F, 3) world space, one row per frame; contacts (K, 2) int,
first and last frame index of each contact (inclusive); weights (F,) in [0, 1].
Matrices (F, 4, 4) world.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .lattice import Lattice
from .rotation import matrix_to_quaternion, quaternion_to_matrix
from .warp import warp_matrices


@dataclass(frozen=True)
class ContactThresholds:
    """Thresholds of contact detection, in world units and frames.

    Attributes:
        speed: a contact starts below this speed (units per frame).
        height: ... and this height above the effector's own floor level (units).
        hysteresis: it lasts while under the thresholds times this factor.
        min_frames: shorter runs are no contact.
        window: speeds are measured over this many frames either side (the
            same span of time at any frame rate: mocap jitter averages out).
        blend: frames over which a held target blends in and out of a contact.
    """

    speed: float
    height: float
    hysteresis: float = 1.5
    min_frames: int = 4
    window: int = 1
    blend: int = 4


#: A foot counts as still below this many leg lengths (hip to ankle) per
#: second, and as low under this share of its leg's length above its floor.
STILL_SPEED = 0.6
LOW_HEIGHT = 0.11
#: Contacts last at least this long (seconds): a run's step is 0.1-0.2 s.
MIN_CONTACT = 0.08
#: Speeds are differences over this time either side of a frame (seconds).
SPEED_WINDOW = 0.025
#: A held target blends in and out of a contact over this time (seconds), in
#: the swing before and after it.
BLEND_TIME = 0.1
#: Frames over which a held target blends in and out of a contact (default).
BLEND_FRAMES = 4


def default_thresholds(leg_length: float, fps: float) -> ContactThresholds:
    """Thresholds in scene units and frames for a leg ``leg_length`` long (world
    units, thigh and shin) played at ``fps`` frames per second: the same
    seconds and shares of the leg at any frame rate and size."""
    fps = max(fps, 1e-6)
    return ContactThresholds(
        speed=STILL_SPEED * leg_length / fps,
        height=LOW_HEIGHT * leg_length,
        min_frames=max(2, round(MIN_CONTACT * fps)),
        window=max(1, round(SPEED_WINDOW * fps)),
        blend=max(1, round(BLEND_TIME * fps)),
    )


def speeds(positions: np.ndarray, window: int = 1) -> np.ndarray:
    """(F,) speed per frame (units per frame): central differences over
    ``window`` frames either side (one-sided at the ends for 1; the ends
    held for more)."""
    if len(positions) < 2:
        return np.zeros(len(positions))
    if window <= 1:
        return np.linalg.norm(np.gradient(positions, axis=0), axis=1)
    padded = np.pad(positions, ((window, window), (0, 0)), mode="edge")
    return np.linalg.norm(padded[2 * window :] - padded[: -2 * window], axis=1) / (2 * window)


def floor_level(positions: np.ndarray, up: int = 2) -> float:
    """The effector's own floor level: a low percentile of its height (robust
    to a few noisy frames below the floor)."""
    return float(np.percentile(positions[:, up], 5))


def _runs(mask: np.ndarray) -> np.ndarray:
    """(R, 2) first and last index of every run of True."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.stack([np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1], axis=1)


def find_contacts(
    positions: np.ndarray, thresholds: ContactThresholds, up: int = 2, floor: float | None = None
) -> np.ndarray:
    """(K, 2) contacts of an end effector moving through ``positions`` (F, 3),
    each grown to the whole span over which the effector stays where it is
    (``still_spans``)."""
    speed = speeds(positions, thresholds.window)
    height = positions[:, up] - (floor_level(positions, up) if floor is None else floor)
    strict = (speed < thresholds.speed) & (height < thresholds.height)
    loose = (speed < thresholds.speed * thresholds.hysteresis) & (
        height < thresholds.height * thresholds.hysteresis
    )
    runs = _runs(loose)
    if not len(runs):
        return np.zeros((0, 2), dtype=int)
    # A loose run is a contact when a strict frame starts it somewhere inside.
    strict_count = np.concatenate([[0], np.cumsum(strict)])
    has_strict = strict_count[runs[:, 1] + 1] - strict_count[runs[:, 0]] > 0
    long_enough = runs[:, 1] - runs[:, 0] + 1 >= thresholds.min_frames
    found = runs[has_strict & long_enough].astype(int)
    return merged(still_spans(positions, found, STILL_SHARE * thresholds.speed))


#: Steps under this share of the still speed (per frame) leave a foot where it is.
STILL_SHARE = 0.05


def still_spans(positions: np.ndarray, contacts: np.ndarray, step: float) -> np.ndarray:
    """(K, 2) ``contacts`` grown over the neighbouring frames that stay within
    ``step`` (units) of the contact's first or last frame: a hold covers the
    whole span where the source effector stands still."""
    contacts = np.asarray(contacts, dtype=int).reshape(-1, 2).copy()
    count = len(positions)
    for k, (start, end) in enumerate(contacts):
        near = np.linalg.norm(positions[: start + 1] - positions[start], axis=1) <= step
        outside = np.flatnonzero(~near)
        contacts[k, 0] = outside[-1] + 1 if len(outside) else 0
        near = np.linalg.norm(positions[end:] - positions[end], axis=1) <= step
        outside = np.flatnonzero(~near)
        contacts[k, 1] = end + outside[0] - 1 if len(outside) else count - 1
    return contacts


def standing_parts(parts: dict, first: int, last: int) -> str:
    """What stands during frames ``first`` to ``last`` (indices, inclusive):
    the names of ``parts`` (name -> (K, 2) contacts, e.g. heel and toe) with
    a contact overlapping them, joined by "and" ("" for none)."""
    return " and ".join(
        name
        for name, runs in parts.items()
        if ((np.asarray(runs)[:, 0] <= last) & (np.asarray(runs)[:, 1] >= first)).any()
    )


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def contact_weights(count: int, contacts: np.ndarray, blend: int = BLEND_FRAMES) -> np.ndarray:
    """(K, F) how much each contact holds each of ``count`` frames: 1 inside,
    a smooth ramp over ``blend`` frames on either side, 0 beyond."""
    contacts = np.asarray(contacts, dtype=int).reshape(-1, 2)
    frames = np.arange(count)[None, :]
    start, end = contacts[:, :1], contacts[:, 1:]
    before = (start - frames) / (blend + 1.0)
    after = (frames - end) / (blend + 1.0)
    return 1.0 - _smoothstep(np.maximum(np.maximum(before, after), 0.0))


def holding(
    count: int, contacts: np.ndarray, blend: int = BLEND_FRAMES
) -> tuple[np.ndarray, np.ndarray]:
    """(F,) the weight with which the strongest contact holds each of ``count``
    frames, and (F,) the frame index that contact anchors (its middle)."""
    weights = contact_weights(count, contacts, blend)
    if not len(weights):
        return np.zeros(count), np.arange(count)
    strongest = np.argmax(weights, axis=0)
    return weights[strongest, np.arange(count)], anchor_frames(contacts)[strongest]


def anchor_frames(contacts: np.ndarray) -> np.ndarray:
    """(K,) the frame index each contact holds: its middle."""
    contacts = np.asarray(contacts, dtype=int).reshape(-1, 2)
    return (contacts[:, 0] + contacts[:, 1]) // 2


def merged(*runs: np.ndarray) -> np.ndarray:
    """(K, 2) the union of sets of contacts (K_i, 2), overlapping or touching
    ones joined: a foot is on the ground while its heel or its toe is."""
    both = np.concatenate([np.asarray(r, dtype=int).reshape(-1, 2) for r in runs])
    if not len(both):
        return np.zeros((0, 2), dtype=int)
    both = both[np.argsort(both[:, 0], kind="stable")]
    # A run starts a new contact where it begins after every earlier one ended.
    ends_before = np.maximum.accumulate(both[:, 1])
    new = np.concatenate([[True], both[1:, 0] > ends_before[:-1] + 1])
    ends = np.maximum.reduceat(both[:, 1], np.flatnonzero(new))
    return np.stack([both[new, 0], ends], axis=1)


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) from ``a`` (N, 4) towards ``b`` (N, 4) by ``t`` (N,),
    the short way."""
    dot = np.einsum("ij,ij->i", a, b)
    b = np.where(dot[:, None] < 0, -b, b)
    dot = np.abs(dot)
    angle = np.arccos(np.clip(dot, -1.0, 1.0))
    small = angle < 1e-6
    sin = np.where(small, 1.0, np.sin(angle))
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * angle) / sin)
    wb = np.where(small, t, np.sin(t * angle) / sin)
    out = wa[:, None] * a + wb[:, None] * b
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def frozen_warp(
    lattices: Sequence[Lattice],
    source: np.ndarray,
    anchor: np.ndarray,
    weight: np.ndarray | float,
    keep_axis: int | None = None,
) -> np.ndarray | None:
    """World matrices (F, 4, 4) of ``source`` (F, 4, 4) warped, where ``weight``
    (F,) is above 0, by the lattice of frame ``anchor`` (F,) instead of their
    own frame's (``lattices``: one per frame, or one for all): during a contact
    the lattice's animation stands still, so a still source foot stays still
    and a moving one moves as the warp of its own motion. None where there is
    nothing to freeze (a single lattice or no contact)."""
    if len(lattices) == 1 or not (weight > 0).any():
        return None
    out = np.empty_like(source)
    for frame in np.unique(anchor[weight > 0]):
        rows = np.flatnonzero((anchor == frame) & (weight > 0))
        out[rows] = warp_matrices(lattices[frame], source[rows], keep_axis).matrices
    return out


def blended(free: np.ndarray, held: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """World matrices (F, 4, 4) from ``free`` towards ``held`` by ``weight`` (F,):
    positions in a straight line, axes turned the short way (exactly ``free``
    at 0 and ``held`` at 1, whatever the round-off of their axes)."""
    out = free.copy()
    full, some = weight >= 1.0, (weight > 0) & (weight < 1.0)
    out[full] = held[full]
    if some.any():
        free_linear, held_linear = free[some, :3, :3], held[some, :3, :3]
        change = held_linear @ np.linalg.inv(free_linear)
        identity = np.tile([1.0, 0.0, 0.0, 0.0], (int(some.sum()), 1))
        turn = quaternion_to_matrix(slerp(identity, matrix_to_quaternion(change), weight[some]))
        out[some, :3, :3] = turn @ free_linear
        w = weight[some, None]
        out[some, :3, 3] = free[some, :3, 3] + w * (held[some, :3, 3] - free[some, :3, 3])
    return out
