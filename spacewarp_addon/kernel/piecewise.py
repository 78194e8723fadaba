"""Piecewise cubics as Blender's Bezier F-curves hold them when every handle
sits a third of the way along its segment (automatic handles and Spacewarp's
fits do): then a segment's frame is linear in the Bezier parameter and its
value a cubic in the frame, so sums and differences of such curves are such
curves again, exactly, on the union of their keys."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: How far (a share of the segment) a handle may sit from a third and still count.
THIRD_TOLERANCE = 1e-4


@dataclass(frozen=True)
class Piecewise:
    """knots (K,) frames; controls (K - 1, 4) Bernstein values of each segment;
    constant before the first knot and after the last (``value`` everywhere
    when there is no segment)."""

    knots: np.ndarray
    controls: np.ndarray
    value: float = 0.0

    @classmethod
    def from_keys(
        cls, co: np.ndarray, left: np.ndarray, right: np.ndarray, linear: np.ndarray
    ) -> Piecewise | None:
        """From (K, 2) keys, left and right handles and (K,) whether each key's
        segment is LINEAR (else BEZIER); None where a handle is off its third."""
        co, left, right = (np.asarray(a, float).reshape(-1, 2) for a in (co, left, right))
        if len(co) == 1:
            return cls(co[:, 0], np.zeros((0, 4)), float(co[0, 1]))
        linear = np.asarray(linear, bool)
        width = np.diff(co[:, 0])
        if (width <= 0).any():
            return None
        third = width / 3.0
        off_right = np.abs(right[:-1, 0] - co[:-1, 0] - third)
        off_left = np.abs(co[1:, 0] - left[1:, 0] - third)
        bezier = ~linear[:-1]
        off = (off_right > THIRD_TOLERANCE * width) | (off_left > THIRD_TOLERANCE * width)
        if (bezier & off).any():
            return None
        y0, y1 = co[:-1, 1], co[1:, 1]
        c1 = np.where(bezier, right[:-1, 1], y0 + (y1 - y0) / 3.0)
        c2 = np.where(bezier, left[1:, 1], y0 + 2.0 * (y1 - y0) / 3.0)
        return cls(co[:, 0], np.column_stack([y0, c1, c2, y1]))

    @classmethod
    def constant(cls, value: float) -> Piecewise:
        """A curve that holds ``value`` everywhere."""
        return cls(np.zeros(1), np.zeros((0, 4)), float(value))

    def on(self, knots: np.ndarray) -> np.ndarray:
        """(M - 1, 4) the Bernstein controls of the curve on each span of
        ``knots`` (M,) sorted, every one of the curve's own knots among them."""
        knots = np.asarray(knots, float)
        start, end = knots[:-1], knots[1:]
        if len(self.controls) == 0:
            return np.full((len(start), 4), self.value)
        if len(knots) == len(self.knots) and np.array_equal(knots, self.knots):
            return self.controls
        middle = (start + end) / 2.0
        segment = np.clip(np.searchsorted(self.knots, middle) - 1, 0, len(self.controls) - 1)
        a, b = self.knots[segment], self.knots[segment + 1]
        s, e = (start - a) / (b - a), (end - a) / (b - a)
        controls = self.controls[segment]
        out = np.column_stack(
            [
                _blossom(controls, s, s, s),
                _blossom(controls, s, s, e),
                _blossom(controls, s, e, e),
                _blossom(controls, e, e, e),
            ]
        )
        out[middle < self.knots[0]] = self.controls[0, 0]
        out[middle > self.knots[-1]] = self.controls[-1, 3]
        return out

    def at(self, frames: np.ndarray) -> np.ndarray:
        """(S,) the curve's values at ``frames`` (S,), constant outside its knots."""
        frames = np.asarray(frames, float)
        if len(self.controls) == 0:
            return np.full(len(frames), self.value)
        x = np.clip(frames, self.knots[0], self.knots[-1])
        segment = np.clip(
            np.searchsorted(self.knots, x, side="right") - 1, 0, len(self.controls) - 1
        )
        a, b = self.knots[segment], self.knots[segment + 1]
        t = ((x - a) / (b - a))[:, None]
        c = self.controls[segment]
        weights = np.hstack([(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t**2 * (1 - t), t**3])
        return np.einsum("sk,sk->s", weights, c)


def _blossom(controls: np.ndarray, t1: float, t2: float, t3: float) -> np.ndarray:
    """The blossom of cubic Bernstein ``controls`` (N, 4) at (t1, t2, t3) (N,)."""
    p = controls
    for t in (t1, t2, t3):
        t = np.asarray(t)[:, None]
        p = p[:, :-1] * (1.0 - t) + p[:, 1:] * t
    return p[:, 0]


def union_knots(curves: Sequence[Piecewise]) -> np.ndarray:
    """The sorted knots of all ``curves``, those closer than 1e-4 frames as one."""
    knots = np.sort(np.concatenate([c.knots for c in curves if len(c.controls)] or [[0.0]]))
    keep = np.concatenate([[True], np.diff(knots) > 1e-4])
    return knots[keep]


def as_keys(knots: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(values (M,), left handles (M, 2), right handles (M, 2)) of Bezier keys at
    ``knots`` (M,) playing the Bernstein ``controls`` (M - 1, 4), handles at
    thirds (the first key's left and the last key's right flat)."""
    values = np.append(controls[:, 0], controls[-1, 3])
    third = np.diff(knots) / 3.0
    left = np.column_stack([knots, values])
    right = np.column_stack([knots, values])
    left[1:, 0] -= third
    left[1:, 1] = controls[:, 2]
    left[0, 0] -= third[0]
    right[:-1, 0] += third
    right[:-1, 1] = controls[:, 1]
    right[-1, 0] += third[-1]
    return values, left, right
