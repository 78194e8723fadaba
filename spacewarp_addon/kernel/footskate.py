"""Foot-skate risks of a warp, from the source motion and the warp alone.

A static warp keeps still points still, so warped IK foot controls stay planted;
what changes is reach: an IK chain whose target the warp carries further than
the chain is long over-reaches (the leg straightens and the foot leaves its
target). FK feet hanging from a warped root are carried rigidly by the root's
new transform and slide during their plants, at about (stretch - 1) times the
root's speed.

Shapes: positions (F, 3) world space; masks and speeds (F,).
"""

from __future__ import annotations

import numpy as np

from .overlay import BEYOND, OK, WARNING

#: A chain warns when stretched beyond this share of its length, and is beyond
#: its reach past 1.
REACH_WARNING = 0.97


def reach_ratio(chain_root: np.ndarray, target: np.ndarray, length: float) -> np.ndarray:
    """(F,) distance from an IK chain's root to its target over the chain's length."""
    return np.linalg.norm(target - chain_root, axis=1) / max(length, 1e-12)


def reach_severity(ratio: np.ndarray, source_ratio: np.ndarray | None = None) -> np.ndarray:
    """(F,) severity of reach ratios (F,): WARNING near the chain's length,
    BEYOND past it; where ``source_ratio`` (F,) is given, only where the warp
    asks for more than the source itself does (a straight source leg is not
    the warp's doing)."""
    severity = np.where(ratio > 1.0, BEYOND, np.where(ratio > REACH_WARNING, WARNING, OK))
    if source_ratio is not None:
        severity = np.where(ratio > source_ratio * (1.0 + 1e-6), severity, OK)
    return severity


def plants(
    positions: np.ndarray,
    speed: float,
    height: float,
    up: int = 2,
    min_frames: int = 3,
) -> np.ndarray:
    """(F,) True where an end effector is planted: it moves less than ``speed``
    (world units per frame) and is lower than ``height`` along axis ``up``, for at
    least ``min_frames`` frames in a row."""
    step = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    moving = np.concatenate([step[:1], step]) if len(step) else np.zeros(len(positions))
    still = (moving < speed) & (positions[:, up] < height)
    edges = np.diff(np.concatenate([[0], still.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    long_enough = ends - starts >= min_frames
    # +1 where a long run starts, -1 after it ends: the running sum marks the runs.
    marks = np.zeros(len(positions) + 1, dtype=int)
    np.add.at(marks, starts[long_enough], 1)
    np.add.at(marks, ends[long_enough], -1)
    return np.cumsum(marks[:-1]) > 0


def slide_speed(warped: np.ndarray, planted: np.ndarray) -> np.ndarray:
    """(F,) how far a warped end effector moves per frame while its source is
    planted (0 elsewhere)."""
    step = np.linalg.norm(np.diff(warped, axis=0), axis=1)
    moving = np.concatenate([step[:1], step]) if len(step) else np.zeros(len(warped))
    return np.where(planted, moving, 0.0)


def slide_severity(speed: np.ndarray, allowed: float) -> np.ndarray:
    """WARNING above ``allowed`` world units per frame, BEYOND above three times it."""
    return np.where(speed > 3 * allowed, BEYOND, np.where(speed > allowed, WARNING, OK))
