"""Curve fitting for bakes and key reduction: cubic Hermite splines, which is
what a Blender F-curve of Bezier keys is when each handle sits a third of the
way to the neighbouring key (the curve is then an exact cubic in the frame, with
a value and a slope per key).

Units: frames on x, channel units on y (scene units, radians, scale factors).
Shapes: K knots (key frames), S samples.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .banded import solve_block_tridiagonal, solve_cyclic_block_tridiagonal


@dataclass(frozen=True)
class HermiteCurve:
    """A cubic Hermite spline: knots (K,) increasing, values (K,), and slopes (K,)
    in value units per frame. ``slopes`` leave each knot; ``slopes_in`` arrive at
    it (None: the same, a smooth C1 curve; otherwise a broken tangent)."""

    knots: np.ndarray
    values: np.ndarray
    slopes: np.ndarray
    slopes_in: np.ndarray | None = None

    @property
    def smooth(self) -> bool:
        return self.slopes_in is None

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        """Values (S,) at ``frames`` (S,); constant beyond the end knots."""
        return evaluate(self.knots, self.values, self.slopes, frames, self.slopes_in)

    def handles(self) -> tuple[np.ndarray, np.ndarray]:
        """Blender Bezier handles, (K, 2) left and (K, 2) right (frame, value), each a
        third of the way to the neighbouring knot (end handles mirror their inner one)."""
        k = self.knots
        gaps = np.diff(k) if len(k) > 1 else np.ones(1)
        left_gap = np.concatenate([gaps[:1], gaps]) / 3.0
        right_gap = np.concatenate([gaps, gaps[-1:]]) / 3.0
        incoming = self.slopes if self.slopes_in is None else self.slopes_in
        left = np.column_stack([k - left_gap, self.values - incoming * left_gap])
        right = np.column_stack([k + right_gap, self.values + self.slopes * right_gap])
        return left, right


def _segments(knots: np.ndarray, frames: np.ndarray):
    """Segment index (S,), local parameter u in [0, 1] (S,) and segment length (S,)."""
    index = np.clip(np.searchsorted(knots, frames, side="right") - 1, 0, len(knots) - 2)
    gap = knots[index + 1] - knots[index]
    u = np.clip((frames - knots[index]) / gap, 0.0, 1.0)
    return index, u, gap


def _hermite(u: np.ndarray):
    u2, u3 = u * u, u * u * u
    return 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2


def evaluate(
    knots: np.ndarray,
    values: np.ndarray | None,
    slopes: np.ndarray,
    frames: np.ndarray,
    slopes_in: np.ndarray | None = None,
) -> np.ndarray:
    """The spline through (knots, values) with ``slopes`` (and ``slopes_in``) at ``frames``."""
    knots = np.asarray(knots, float)
    frames = np.asarray(frames, float)
    if len(knots) == 1:
        return np.full(frames.shape, float(values[0]))
    incoming = slopes if slopes_in is None else slopes_in
    i, u, gap = _segments(knots, frames)
    h00, h10, h01, h11 = _hermite(u)
    return (
        h00 * values[i] + h10 * gap * slopes[i] + h01 * values[i + 1] + h11 * gap * incoming[i + 1]
    )


def finite_difference_slopes(knots: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Catmull-Rom-like slopes: central differences, one-sided at the ends."""
    if len(knots) < 2:
        return np.zeros(len(knots))
    return np.gradient(values, knots)


#: Weight of the pull towards finite-difference slopes: keeps slopes defined
#: where a segment has no sample inside (keys on consecutive frames).
_REGULARIZATION = 1e-6


def _normal_equations(
    knots: np.ndarray, frames: np.ndarray, targets: np.ndarray, values: np.ndarray | None
):
    """Block-tridiagonal normal equations of the least-squares spline: per knot
    (K,) a block of its unknowns (value and slope, or the slope alone when
    ``values`` (K,) are given): diagonal (K, b, b), lower (K - 1, b, b) (knot
    i + 1 against knot i), rhs (K, b), and the largest design entry (the
    regularization's scale). A sample in span i touches only knots i and i + 1."""
    k = len(knots)
    i, u, gap = _segments(knots, frames)
    h00, h10, h01, h11 = _hermite(u)
    if values is None:
        left = np.stack([h00, h10 * gap], axis=1)  # (S, 2) coefficients of knot i
        right = np.stack([h01, h11 * gap], axis=1)  # of knot i + 1
        rhs_samples = targets
    else:
        left, right = (h10 * gap)[:, None], (h11 * gap)[:, None]
        rhs_samples = targets - h00 * values[i] - h01 * values[i + 1]
    b = left.shape[1]
    scale = max(float(np.abs(left).max()), float(np.abs(right).max()), 1e-12)

    def summed(index: np.ndarray, weights: np.ndarray, length: int):
        return np.bincount(index, weights=weights, minlength=length)

    diagonal = np.empty((k, b, b))
    lower = np.empty((k - 1, b, b))
    for r in range(b):
        for c in range(b):
            diagonal[:, r, c] = summed(i, left[:, r] * left[:, c], k) + summed(
                i + 1, right[:, r] * right[:, c], k
            )
            lower[:, r, c] = summed(i, right[:, r] * left[:, c], k - 1)
    rhs = np.stack(
        [summed(i, left[:, r] * rhs_samples, k) + summed(i + 1, right[:, r] * rhs_samples, k)
         for r in range(b)], axis=1
    )  # fmt: skip
    return diagonal, lower, rhs, scale


def fit(
    knots: np.ndarray,
    frames: np.ndarray,
    targets: np.ndarray,
    values: np.ndarray | None = None,
    periodic: bool = False,
) -> HermiteCurve:
    """Least-squares spline through ``targets`` (S,) sampled at ``frames`` (S,).

    With ``values`` (K,) given they are kept and only the slopes are fitted (the
    paper's "change only the values of existing key frames", plus handles);
    otherwise values and slopes are fitted together. ``periodic`` ties the last
    knot's slope (and value) to the first one's, for cycles. The normal
    equations are block tridiagonal (``_normal_equations``), solved in O(K).
    """
    knots = np.asarray(knots, float)
    frames = np.asarray(frames, float)
    targets = np.asarray(targets, float)
    k = len(knots)
    if k == 1:
        value = float(values[0]) if values is not None else float(np.mean(targets))
        return HermiteCurve(knots, np.array([value]), np.zeros(1))
    kept = None if values is None else np.asarray(values, float)
    diagonal, lower, rhs, scale = _normal_equations(knots, frames, targets, kept)
    reference_values = np.interp(knots, frames, targets) if kept is None else kept
    prior = finite_difference_slopes(knots, reference_values)
    # A light pull towards finite-difference slopes (rows of weight w in the
    # least squares, w^2 in the normal equations), on the slope unknown.
    weight = (_REGULARIZATION * scale) ** 2
    diagonal[:, -1, -1] += weight
    rhs[:, -1] += weight * prior
    if periodic:
        # Tied unknowns: the last knot's are the first one's.
        diagonal[0] += diagonal[-1]
        rhs[0] += rhs[-1]
        solved = solve_cyclic_block_tridiagonal(
            diagonal[:-1], lower[:-1], lower[-1].T, rhs[:-1, :, None]
        )[..., 0]
        solved = np.concatenate([solved, solved[:1]])
    else:
        solved = solve_block_tridiagonal(diagonal, lower, rhs[:, :, None])[..., 0]
    if kept is None:
        return HermiteCurve(knots, solved[:, 0], solved[:, 1])
    return HermiteCurve(knots, kept.copy(), solved[:, 0])


def max_error(curve: HermiteCurve, frames: np.ndarray, targets: np.ndarray) -> float:
    return float(np.abs(curve(frames) - targets).max()) if len(frames) else 0.0


#: Share of the tolerance a curve may turn back by on a span whose targets do
#: not turn (the dead band of "no new turning point").
TURN_SHARE = 0.02


def _rises(values: np.ndarray, dead_band: float) -> bool:
    """Whether ``values`` never come back down by more than ``dead_band``."""
    return bool((np.maximum.accumulate(values) - values).max() <= dead_band)


def _direction(values: np.ndarray, dead_band: float, ends: bool = False):
    """(leaving, arriving, monotone) of the targets of one span, ends included:
    +1 or -1 each where they rise or fall (the same where they do not turn, the
    two where they turn once), 0 where they stay flat within ``dead_band``,
    NaN where they turn more than once; with ``ends`` there the way they first
    leave and last arrive (past the dead band): a cubic leaving and arriving so
    turns once where they turn an odd number of times, else twice at most."""
    if values.max() - values.min() <= dead_band:
        return 0.0, 0.0, True
    for sign in (1.0, -1.0):
        signed = sign * values
        if signed[-1] > signed[0] and _rises(signed, dead_band):
            return sign, sign, True
        # One turn: up to the extreme, then back down past the dead band.
        top = int(np.argmax(signed))
        peak = signed[top]
        turned = peak - signed[0] > dead_band and peak - signed[-1] > dead_band
        if turned and _rises(signed[: top + 1], dead_band) and _rises(-signed[top:], dead_band):
            return sign, -sign, False
    if ends:
        # Where they never leave an end by more than the dead band: flat there.
        away = np.flatnonzero(np.abs(values - values[0]) > dead_band)
        leaving = np.sign(values[away[0]] - values[0]) if len(away) else 0.0
        away = np.flatnonzero(np.abs(values - values[-1]) > dead_band)
        arriving = np.sign(values[-1] - values[away[-1]]) if len(away) else 0.0
        return leaving, arriving, False
    return np.nan, np.nan, False


def _slope_bounds(direction: float, monotone: bool, secant: float):
    """(low, high) of an end slope of a span leaving or arriving in
    ``direction`` (``_direction``): the span's sign, at most three times its
    ``secant`` (absolute) where it is monotone, 0 where it is flat, free (NaN)."""
    if np.isnan(direction):
        return -np.inf, np.inf
    if direction == 0:
        return 0.0, 0.0
    cap = 3.0 * secant if monotone else np.inf
    return (0.0, cap) if direction > 0 else (-cap, 0.0)


def _span_directions(
    knots: np.ndarray,
    values: np.ndarray | None,
    frames: np.ndarray,
    targets: np.ndarray,
    dead_band: float | None,
    ends: bool = False,
):
    """Per span (K-1,), the directions the curve must leave its first knot and
    enter its second (see ``_direction``; NaN: the curve may turn there as it
    likes), and whether the span is monotone (its slopes then at most three
    times its secant). ``frames`` (S,) increase."""
    count = len(knots) - 1
    start, end = np.full(count, np.nan), np.full(count, np.nan)
    monotone = np.zeros(count, dtype=bool)
    edges = np.searchsorted(frames, knots, side="left")
    edges[-1] = len(frames)
    for i in range(count):
        lo, hi = edges[i], edges[i + 1]
        inside = np.concatenate([[values[i]], targets[lo:hi], [values[i + 1]]])
        start[i], end[i], monotone[i] = _direction(inside, dead_band, ends)
    return start, end, monotone


def limit_turns(
    curve: HermiteCurve,
    frames: np.ndarray,
    targets: np.ndarray,
    dead_band: float,
    periodic: bool = False,
    ends: bool = False,
) -> HermiteCurve:
    """``curve`` with its slopes limited so that no span turns more often than
    its ``targets`` (S,) at ``frames`` (S,): where they do not turn, slopes of
    the span's sign, at most three times its secant (Fritsch and Carlson
    1980), flat ends where they stay flat; where they turn once, leaving and
    arriving as they do (with ``ends`` also where they turn more often, see
    ``_direction``). A periodic curve's end slopes stay one."""
    knots, values = curve.knots, curve.values
    if len(knots) < 2:
        return curve
    start, end, monotone = _span_directions(knots, values, frames, targets, dead_band, ends)
    secant = np.abs(np.diff(values) / np.diff(knots))
    out = curve.slopes.copy()
    into = curve.slopes.copy() if curve.slopes_in is None else curve.slopes_in.copy()

    def bounds(i: int, d: np.ndarray):
        return _slope_bounds(d, monotone[i], secant[i])

    lows_out, highs_out = np.full(len(knots), -np.inf), np.full(len(knots), np.inf)
    lows_in, highs_in = lows_out.copy(), highs_out.copy()
    for i in range(len(knots) - 1):
        lows_out[i], highs_out[i] = bounds(i, start[i])
        lows_in[i + 1], highs_in[i + 1] = bounds(i, end[i])
    if curve.slopes_in is None or periodic:
        # One slope per knot (and a cycle's ends are one knot): both spans bound it.
        low, high = np.maximum(lows_out, lows_in), np.minimum(highs_out, highs_in)
        if periodic:
            low[0] = low[-1] = max(low[0], low[-1])
            high[0] = high[-1] = min(high[0], high[-1])
        out = np.clip(out, low, high)
        into = np.clip(into, low, high)
        if periodic:
            into[-1] = out[0]
        if curve.slopes_in is None:
            return HermiteCurve(knots, values, out)
        return HermiteCurve(knots, values, out, into)
    return HermiteCurve(
        knots, values, np.clip(out, lows_out, highs_out), np.clip(into, lows_in, highs_in)
    )


def without_new_turns(
    curve: HermiteCurve,
    frames: np.ndarray,
    targets: np.ndarray,
    tolerance: float | None,
    candidates: np.ndarray | None,
    periodic: bool = False,
) -> HermiteCurve:
    """``curve`` (within ``tolerance`` of ``targets`` (S,) at ``frames`` (S,))
    with ``limit_turns``; where the limit costs the tolerance, a knot is added
    in each span that misses, at the candidate frame nearest its largest miss
    (value: the target there), and the slopes are fitted again, a few times
    over. ``curve`` itself if that does not meet the tolerance."""
    dead_band = TURN_SHARE * tolerance
    candidates = np.asarray(candidates, float)
    current = curve
    for _ in range(8):
        limited = limit_turns(current, frames, targets, dead_band, periodic)
        error = np.abs(limited(frames) - targets)
        if error.max() <= tolerance:
            return limited
        knots = limited.knots
        span = np.clip(np.searchsorted(knots, frames, side="right") - 1, 0, len(knots) - 2)
        added = []
        for i in np.unique(span[error > tolerance]):
            inside = candidates[(candidates > knots[i]) & (candidates < knots[i + 1])]
            if not len(inside):
                continue
            rows = np.flatnonzero(span == i)
            worst = frames[rows[np.argmax(error[rows])]]
            added.append(inside[np.argmin(np.abs(inside - worst))])
        if not added:
            break
        new_knots = np.union1d(knots, added)
        values = np.interp(new_knots, frames, targets)
        values[np.searchsorted(new_knots, knots)] = limited.values
        current = fit(new_knots, frames, targets, values=values, periodic=periodic)
    return curve


#: Reweighted least-squares steps (Lawson) towards the smallest largest error.
_MINIMAX_STEPS = 10


def _segment_slopes(
    a: float,
    b: float,
    value_a: float,
    value_b: float,
    frames: np.ndarray,
    targets: np.ndarray,
    dead_band: float | None = None,
    tolerance: float | None = None,
):
    """Least-squares end slopes of one cubic segment [a, b] with its end values
    fixed, and its largest error over the samples (frames, targets) inside.
    With ``dead_band`` the slopes keep within the bounds that add no turning
    point the targets do not have (``_slope_bounds``): the least squares over
    that box (a 2-variable problem: inside, or on one of its edges). With
    ``tolerance``, where the least squares miss it by less than as much again,
    Lawson's reweighting moves the slopes towards the smallest largest error
    (the samples that miss most weigh most) until they meet it."""
    gap = b - a
    u = (frames - a) / gap
    h00, h10, h01, h11 = _hermite(u)
    rhs = targets - h00 * value_a - h01 * value_b
    c0, c1 = h10 * gap, h11 * gap
    chord = (value_b - value_a) / gap
    box_a, box_b = _dead_band_boxes(value_a, value_b, targets, dead_band, chord)

    def solve(weights: np.ndarray):
        w0, w1 = (c0, c1) if weights is None else (c0 * weights, c1 * weights)
        # 2x2 normal equations, lightly pulled towards the chord slope.
        reg = 1e-9 * max(float(w0 @ c0 + w1 @ c1), 1e-12)
        m00, m01, m11 = w0 @ c0 + reg, w0 @ c1, w1 @ c1 + reg
        r0, r1 = w0 @ rhs + reg * chord, w1 @ rhs + reg * chord
        det = m00 * m11 - m01 * m01
        slope_a = (m11 * r0 - m01 * r1) / det
        slope_b = (m00 * r1 - m01 * r0) / det
        if not (box_a[0] <= slope_a <= box_a[1] and box_b[0] <= slope_b <= box_b[1]):
            slope_a, slope_b = _box_least_squares((m00, m01, m11, r0, r1), box_a, box_b)
        return slope_a, slope_b, rhs - c0 * slope_a - c1 * slope_b

    slope_a, slope_b, residual = solve(None)
    if not len(frames):
        return slope_a, slope_b, 0.0
    error = float(np.abs(residual).max())
    if tolerance is not None and tolerance < error < 2.0 * tolerance:
        weights = np.ones(len(frames))
        for _ in range(_MINIMAX_STEPS):
            weights = weights * np.abs(residual)
            total = weights.sum()
            if not total > 0:
                break
            weights /= total
            trial_a, trial_b, residual = solve(weights)
            trial = float(np.abs(residual).max())
            if trial < error:
                slope_a, slope_b, error = trial_a, trial_b, trial
            if error <= tolerance:
                break
    return slope_a, slope_b, error


def _dead_band_boxes(
    value_a: float, value_b: float, targets: np.ndarray, dead_band: float | None, chord: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """(low, high) slope bounds at each end of a segment that add no turning point
    its targets do not have (``_slope_bounds``); unbounded without a dead band."""
    if dead_band is None:
        return (-np.inf, np.inf), (-np.inf, np.inf)
    inside = np.concatenate([[value_a], targets, [value_b]])
    leave, arrive, monotone = _direction(inside, dead_band, ends=True)
    return _slope_bounds(leave, monotone, abs(chord)), _slope_bounds(arrive, monotone, abs(chord))


def _box_least_squares(
    normal: tuple[float, float, float, float, float],
    box_a: tuple[float, float],
    box_b: tuple[float, float],
):
    """Minimizer (x, y) of the convex quadratic with normal equations ``normal``
    (m00, m01, m11, r0, r1) over the box ``box_a`` x ``box_b``: the unconstrained
    optimum being outside, the best of the four edges' optima."""
    m00, m01, m11, r0, r1 = normal

    def cost(x: float, y: float):
        return 0.5 * (m00 * x * x + 2 * m01 * x * y + m11 * y * y) - r0 * x - r1 * y

    best = None
    for x in box_a:
        if np.isfinite(x):
            y = float(np.clip((r1 - m01 * x) / m11, *box_b))
            best = min(best or (np.inf, 0.0, 0.0), (cost(x, y), x, y))
    for y in box_b:
        if np.isfinite(y):
            x = float(np.clip((r0 - m01 * y) / m00, *box_a))
            best = min(best or (np.inf, 0.0, 0.0), (cost(x, y), x, y))
    return best[1], best[2]


def _cover(
    frames: np.ndarray, targets: np.ndarray, candidates: np.ndarray, value_at: np.ndarray,
    tolerance: float, first: int, last: int, dead_band: float | None = None,
    minimax: bool = False,
):  # fmt: skip
    """Greedy cover of candidate indices first..last by cubic segments within
    ``tolerance`` (end values fixed, end slopes fitted, with ``dead_band``
    within the bounds that add no turning point, with ``minimax`` reweighted
    towards the tolerance where least squares just miss it); then every knot
    whose two segments fit as one is taken out. Returns the chosen indices and,
    per segment, its (slope out, slope in)."""
    order = np.searchsorted(frames, candidates)

    def segment(i: int, j: int):
        lo, hi = order[i], np.searchsorted(frames, candidates[j], side="right")
        return _segment_slopes(
            candidates[i], candidates[j], value_at[i], value_at[j], frames[lo:hi],
            targets[lo:hi], dead_band, tolerance if minimax else None,
        )  # fmt: skip

    chosen = [first]
    i = first
    while i < last:
        best = i + 1
        step = 1
        # Exponential search for a segment that does not fit, then bisection.
        while best + step <= last:
            if segment(i, best + step)[2] > tolerance:
                break
            best += step
            step *= 2
        low, high = best, min(best + step, last + 1)
        while high - low > 1:
            mid = (low + high) // 2
            if segment(i, mid)[2] <= tolerance:
                low = mid
            else:
                high = mid
        chosen.append(low)
        i = low
    # A greedy cover can overshoot a knot and pay for it later: take out every
    # knot whose two segments fit as one.
    removed = True
    while removed and len(chosen) > 2:
        removed = False
        j = 1
        while j < len(chosen) - 1:
            if segment(chosen[j - 1], chosen[j + 1])[2] <= tolerance:
                del chosen[j]
                removed = True
            else:
                j += 1
    slopes = [segment(a, b)[:2] for a, b in itertools.pairwise(chosen)]
    return chosen, slopes


def _assemble(
    knots: np.ndarray, values: np.ndarray | None, segment_slopes: np.ndarray
) -> HermiteCurve:
    """A spline from per-segment (slope out, slope in) pairs: smooth (C1) when
    they agree at every knot, else with broken tangents."""
    out = np.array([*(s[0] for s in segment_slopes), segment_slopes[-1][1]])
    into = np.array([segment_slopes[0][0], *(s[1] for s in segment_slopes)])
    if np.allclose(out, into, rtol=0, atol=1e-12):
        return HermiteCurve(knots, values, out)
    return HermiteCurve(knots, values, out, into)


def refine_spans(
    knots: np.ndarray,
    frames: np.ndarray,
    targets: np.ndarray,
    tolerance: float,
    candidates: np.ndarray | None = None,
    periodic: bool = False,
) -> HermiteCurve:
    """Keep ``knots``, and insert the fewest knots where the error is largest:
    the smooth least-squares spline on the knots (values at the targets) is kept
    on every span between knots where it is within ``tolerance``; each span that
    misses is covered anew by cubics that fit. The result is refitted smooth
    where that stays within tolerance, else keeps its broken tangents."""
    frames = np.asarray(frames, float)
    targets = np.asarray(targets, float)
    knots = np.unique(np.asarray(knots, float))
    if candidates is None:
        candidates = frames[np.isclose(frames, np.round(frames))]
    candidates = np.unique(np.concatenate([np.asarray(candidates, float), knots]))
    candidates = candidates[(candidates >= knots[0]) & (candidates <= knots[-1])]
    inside = (frames >= knots[0]) & (frames <= knots[-1])
    frames, targets = frames[inside], targets[inside]
    value_at = np.interp(candidates, frames, targets)
    start_values = np.interp(knots, frames, targets)
    if periodic:
        start_values[0] = start_values[-1] = (start_values[0] + start_values[-1]) / 2.0
    smooth = fit(knots, frames, targets, values=start_values, periodic=periodic)
    error = np.abs(smooth(frames) - targets)
    if error.max() <= tolerance:
        return without_new_turns(smooth, frames, targets, tolerance, candidates, periodic)
    index = np.searchsorted(candidates, knots)
    chosen, segment_slopes = [index[0]], []
    for a, b in itertools.pairwise(index):
        span = (frames >= candidates[a]) & (frames <= candidates[b])
        if error[span].max() <= tolerance:
            chosen.append(b)
            segment_slopes.append(
                (
                    smooth.slopes[np.searchsorted(knots, candidates[a])],
                    smooth.slopes[np.searchsorted(knots, candidates[b])],
                )
            )
            continue
        picked, slopes = _cover(frames, targets, candidates, value_at, tolerance, a, b)
        chosen.extend(picked[1:])
        segment_slopes.extend(slopes)
    new_knots = candidates[chosen]
    values = value_at[chosen]
    again = fit(new_knots, frames, targets, values=values, periodic=periodic)
    if max_error(again, frames, targets) <= tolerance:
        return without_new_turns(again, frames, targets, tolerance, candidates, periodic)
    curve = _assemble(new_knots, values, segment_slopes)
    if periodic:
        # A cycle leaves its last knot as it enters its first.
        slopes_in = curve.slopes if curve.slopes_in is None else curve.slopes_in.copy()
        slope = (curve.slopes[0] + slopes_in[-1]) / 2.0
        out, into = curve.slopes.copy(), slopes_in.copy()
        out[0] = into[-1] = slope
        curve = HermiteCurve(curve.knots, curve.values, out, into)
    return without_new_turns(curve, frames, targets, tolerance, candidates, periodic)


def simplify(
    frames: np.ndarray, targets: np.ndarray, tolerance: float, candidates: np.ndarray | None = None
) -> HermiteCurve:
    """Few knots whose spline stays within ``tolerance`` of ``targets`` (S,) at
    every sample frame (S,), for instance every frame and quarter frame.

    Knot values are the targets there. From each knot the next one goes as far
    as a single cubic, with its two end slopes fitted by least squares within
    the bounds that add no turning point (``_slope_bounds``), stays within
    tolerance (a greedy cover), and knots whose neighbours' segments fit as one
    are taken out again. The result is then refitted as one smooth curve
    (values and slopes together, or slopes alone) with its slopes limited the
    same way (``limit_turns``); where that fails the tolerance, the segments
    keep their own slopes (broken tangents). Candidate
    knot frames default to the whole-numbered sample frames; the first and last
    always stay.
    """
    frames = np.asarray(frames, float)
    targets = np.asarray(targets, float)
    if candidates is None:
        candidates = frames[np.isclose(frames, np.round(frames))]
    candidates = np.asarray(candidates, float)
    inside = (frames >= candidates[0]) & (frames <= candidates[-1])
    frames, targets = frames[inside], targets[inside]
    value_at = np.interp(candidates, frames, targets)
    if len(candidates) < 2:
        return HermiteCurve(candidates, value_at, np.zeros(len(candidates)))
    dead_band = TURN_SHARE * tolerance
    chosen, segment_slopes = _cover(
        frames, targets, candidates, value_at, tolerance, 0, len(candidates) - 1, dead_band,
        minimax=True,
    )  # fmt: skip
    knots = candidates[chosen]
    values = value_at[chosen]
    # The cover's segments add no turning point (their slopes kept within the
    # bounds): one smooth curve on the same knots where that, limited the same
    # way, still fits; else the segments' own (broken) tangents, no key added.
    for kept in (None, values):
        smooth = fit(knots, frames, targets, values=kept)
        limited = limit_turns(smooth, frames, targets, dead_band, ends=True)
        if max_error(limited, frames, targets) <= tolerance:
            return limited
    curve = _assemble(knots, values, segment_slopes)
    return without_new_turns(curve, frames, targets, tolerance, candidates)
