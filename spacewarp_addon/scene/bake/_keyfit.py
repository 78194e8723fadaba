"""Writing one warped channel into its F-curve: keeping the animator's keys where
that is enough, falling back where it is not.

``KEEP_KEYS``: the keys inside the range keep their frames and get the warped
values; if the curve then misses the target somewhere, their Bezier handles are
fitted by least squares; if it still misses, ``REFINE`` inserts the fewest extra
keys where the error is largest, ``CHANNEL`` bakes the channel on every frame
and simplifies it. Errors are measured on the curve as Blender evaluates it, at
every frame of the range and half-way between frames (there against a cubic
through the per-frame targets).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy

import numpy as np

from ...kernel.curves import evaluate as evaluate_spline
from ...kernel.curves import finite_difference_slopes, fit, refine_spans, simplify
from ..blender.actions import (
    enum_name,
    enum_value,
    is_cyclic,
    read_keys,
    repeats_plainly,
    rewrite_range,
    write_keys,
)
from .simplify import simplify_fcurve, simplify_fcurve_to, write_curve


@dataclass
class ChannelFit:
    """What happened to one channel component."""

    path: str
    index: int
    keys_before: int
    keys_after: int
    error: float
    method: str  # "values", "handles", "refine", "channel", "all frames", "new", "affine"
    #: (F,) what the written curve plays at every frame of the range, where the
    #: fit measured it (saves evaluating it again for the report).
    played: np.ndarray | None = field(default=None, repr=False, compare=False)
    #: What else happened to the curve, for the report (its cycle unrolled or added).
    note: str = ""

    def as_dict(self) -> dict:
        return {
            "path": self.path,
            "index": self.index,
            "keys_before": self.keys_before,
            "keys_after": self.keys_after,
            "error": self.error,
            "method": self.method,
            "note": self.note,
        }

    @property
    def fell_back(self) -> bool:
        """Whether it needed more than its own keys: keys added (refine), or the
        channel keyed again (channel)."""
        return self.method == "channel" or (
            self.method == "refine" and self.keys_after > self.keys_before
        )


def half_frame_samples(frames: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample frames at every frame and half frame of the range, and the targets
    there (a cubic through the per-frame targets between frames)."""
    samples = np.linspace(frames[0], frames[-1], 2 * len(frames) - 1)
    slopes = finite_difference_slopes(frames, targets)
    return samples, evaluate_spline(frames, targets, slopes, samples)


def fit_samples(
    frames: np.ndarray, targets: np.ndarray, between: tuple | None = None
) -> tuple[np.ndarray, np.ndarray, int]:
    """(sample frames (S,), targets there (S,), stride of the whole frames in
    them) a channel is fitted and measured at: with ``between`` (frames (k (F -
    1),) between each two of ``frames``, targets evaluated there) those and
    every frame; else every frame and half frame, the targets between frames a
    cubic through the per-frame ones."""
    if between is None:
        samples, wanted = half_frame_samples(frames, targets)
        return samples, wanted, 2
    at, values = (np.asarray(a, dtype=float) for a in between)
    per = len(at) // (len(frames) - 1)

    def woven(whole: dict, inner: dict):
        body = np.concatenate([whole[:-1, None], inner.reshape(-1, per)], axis=1)
        return np.append(body.ravel(), whole[-1])

    return woven(np.asarray(frames, float), at), woven(np.asarray(targets, float), values), per + 1


def curve_error(fcurve: bpy.types.FCurve, samples: np.ndarray, targets: np.ndarray) -> float:
    """Largest difference between the played curve and ``targets`` at ``samples``."""
    return measured(fcurve, samples, targets)[0]


def measured(
    fcurve: bpy.types.FCurve, samples: np.ndarray, targets: np.ndarray
) -> tuple[float, np.ndarray]:
    """(largest difference from ``targets``, the curve's values) at ``samples``
    (``fit_samples``: every frame and the frames between)."""
    # ``evaluate``'s calls, the method looked up once (a third of their cost).
    play = fcurve.evaluate
    values = np.fromiter(map(play, np.asarray(samples, float).tolist()), float, len(samples))
    return float(np.abs(values - targets).max()), values


def _inside(keys: dict, first: float, last: float):
    frames = keys["co"][0::2]
    return (frames >= first - 1e-4) & (frames <= last + 1e-4)


_AUTOMATIC = ("AUTO", "AUTO_CLAMPED")


def _restore_handle_types(
    fcurve: bpy.types.FCurve,
    original: dict,
    samples: np.ndarray,
    wanted: np.ndarray,
    tolerance: float,
):
    """Give the animator's keys back their automatic handles (Auto, Auto
    Clamped) wherever the curve stays within ``tolerance`` of ``wanted`` at
    ``samples`` with them, a key at a time; returns (error, played) of the curve
    as left. An automatic handle depends only on where its own key and its
    neighbours are, so each key can be tried alone."""
    frames = original["co"][0::2]
    lefts, rights = original["handle_left_type"], original["handle_right_type"]
    automatic = {
        round(float(f), 3): (enum_name("handle_left_type", lt), enum_name("handle_right_type", rt))
        for f, lt, rt in zip(frames, lefts, rights, strict=True)
    }
    error, played = measured(fcurve, samples, wanted)
    # The same margin the fits keep: a restored handle never spends it.
    limit = max(error, 0.9 * tolerance)
    points = fcurve.keyframe_points
    # By index, each key looked up again: ``update`` reallocates the keys, and a
    # Python reference to one kept across it points at freed memory.
    for i in range(len(points)):
        key = points[i]
        types = automatic.get(round(key.co[0], 3))
        if types is None or not all(t in _AUTOMATIC for t in types):
            continue
        if (key.handle_left_type, key.handle_right_type) == types:
            continue
        saved = (key.handle_left_type, key.handle_right_type, tuple(key.handle_left),
                 tuple(key.handle_right))  # fmt: skip
        key.handle_left_type, key.handle_right_type = types
        fcurve.update()
        trial, trial_played = measured(fcurve, samples, wanted)
        if trial <= limit:
            error, played = trial, trial_played
            continue
        key = points[i]
        key.handle_left_type, key.handle_right_type = saved[0], saved[1]
        key.handle_left, key.handle_right = saved[2], saved[3]
        fcurve.update()
    return error, played


def _restores(path: str) -> bool:
    """Whether a channel gets its automatic handles back where it can: not the
    rotation components, whose tolerance the whole rotation shares (a component
    spending its own tolerance on handles pushes the rotation out of it)."""
    return not path.startswith("rotation")


def _keyed_on_every_frame(key_frames: np.ndarray, frames: np.ndarray) -> bool:
    return len(key_frames) == len(frames) and bool(np.all(np.abs(key_frames - frames) < 1e-3))


def _set_inside(
    keys: dict,
    inside: np.ndarray,
    values: np.ndarray,
    handles: tuple[np.ndarray, np.ndarray] | None = None,
):
    """Key dict with the inside keys' values (and handles) replaced."""
    out = {k: v.copy() for k, v in keys.items()}
    co = out["co"].reshape(-1, 2)
    left = out["handle_left"].reshape(-1, 2)
    right = out["handle_right"].reshape(-1, 2)
    shift = values - co[inside, 1]
    co[inside, 1] = values
    if handles is None:
        # Keep each handle's shape: move it with its key (Blender recomputes
        # automatic handles anyway).
        left[inside, 1] += shift
        right[inside, 1] += shift
    else:
        left[inside] = handles[0]
        right[inside] = handles[1]
        aligned = enum_value("handle_left_type", "ALIGNED")
        out["handle_left_type"][inside] = aligned
        out["handle_right_type"][inside] = aligned
    return out


def write_every_frame(
    fcurve: bpy.types.FCurve,
    frames: np.ndarray,
    targets: np.ndarray,
    path: str,
    index: int,
    simplify_tolerance: float | None = None,
    between: tuple[np.ndarray, np.ndarray] | None = None,
):
    """Key every frame (the curve then passes through every target); with
    ``simplify_tolerance``, simplify the result after and measure its error
    (``between``: see ``fit_samples``)."""
    before = len(fcurve.keyframe_points)
    rewrite_range(fcurve, frames, targets, frames[0], frames[-1])
    error, played = 0.0, None
    if simplify_tolerance is not None:
        # Simplified against the warped motion itself (between frames too, where
        # known), not against the every-frame curve: the error reported is then
        # the one the tolerance bounds.
        samples, wanted, stride = fit_samples(frames, targets, between)
        simplify_fcurve_to(fcurve, samples, wanted, simplify_tolerance, frames[0], frames[-1])
        error, values = measured(fcurve, samples, wanted)
        played = values[::stride]
    elif not any(not m.mute for m in fcurve.modifiers if m.type != "CYCLES"):
        # A key on every frame: at its keys a curve plays the keys' (float32) values.
        played = np.asarray(targets, np.float32).astype(float)
    keys = len(fcurve.keyframe_points)
    return ChannelFit(path, index, before, keys, error, "all frames", played)


def new_channel(
    fcurve: bpy.types.FCurve,
    frames: np.ndarray,
    targets: np.ndarray,
    tolerance: float,
    path: str,
    index: int,
    between: tuple[np.ndarray, np.ndarray] | None = None,
) -> ChannelFit:
    """A channel that had no keys in the range: few keys, in the spirit of KEEP_KEYS."""
    samples, wanted, stride = fit_samples(frames, targets, between)
    curve = simplify(samples, wanted, tolerance, frames)
    write_curve(fcurve, curve, frames[0], frames[-1])
    error, values = measured(fcurve, samples, wanted)
    keys = len(fcurve.keyframe_points)
    return ChannelFit(path, index, 0, keys, error, "new", values[::stride])


@dataclass(frozen=True)
class _KeptKeys:
    """One Keep Keys fit of a curve: its keys as they were and what they must meet.

    Attributes:
        fcurve: the curve. original: its keys as read before the fit.
        inside: (K,) which keys are inside the range; key_frames (k,) their
            frames, values (k,) the targets there.
        samples, wanted, stride: where the curve is measured and against what
            (``fit_samples``); every ``stride``-th sample is a frame.
        tolerance: the largest error allowed. cyclic: its keys make a cycle.
        path, index: the channel component. before: its key count before.
    """

    fcurve: object
    original: dict
    inside: np.ndarray
    key_frames: np.ndarray
    values: np.ndarray
    samples: np.ndarray
    wanted: np.ndarray
    stride: int
    tolerance: float
    cyclic: bool
    path: str
    index: int
    before: int

    def measured(self) -> tuple[float, np.ndarray]:
        """The curve's largest error and what it plays at the samples."""
        return measured(self.fcurve, self.samples, self.wanted)

    def restored(self) -> tuple[float, np.ndarray]:
        """``measured`` after the original handle types are put back where they hold."""
        return _restore_handle_types(
            self.fcurve, self.original, self.samples, self.wanted, self.tolerance
        )

    def result(self, keys: int, error: float, played: np.ndarray, method: str) -> ChannelFit:
        return ChannelFit(
            self.path, self.index, self.before, keys, error, method, played[:: self.stride]
        )


def keep_keys(
    fcurve: bpy.types.FCurve,
    frames: np.ndarray,
    targets: np.ndarray,
    tolerance: float,
    fallback: str,
    path: str,
    index: int,
    between: tuple[np.ndarray, np.ndarray] | None = None,
) -> ChannelFit:
    """Fit ``targets`` (F,) at ``frames`` (F,) into ``fcurve`` keeping its keys
    (``between``: the targets between frames, see ``fit_samples``)."""
    original = read_keys(fcurve)
    before = len(fcurve.keyframe_points)
    first, last = float(frames[0]), float(frames[-1])
    inside = _inside(original, first, last)
    if not inside.any():
        return new_channel(fcurve, frames, targets, tolerance, path, index, between)
    samples, wanted, stride = fit_samples(frames, targets, between)
    key_frames = original["co"][0::2][inside].astype(float)
    slopes = finite_difference_slopes(frames, targets)
    values = evaluate_spline(frames, targets, slopes, key_frames)
    cyclic = is_cyclic(fcurve) and inside[0] and inside[-1] and len(key_frames) > 1
    if cyclic and repeats_plainly(fcurve):
        # A plain cycle stays one: its first and last keys agree (a cycle with
        # offset keeps its own ends: the offset is their difference).
        values[0] = values[-1] = (values[0] + values[-1]) / 2.0
    kept = _KeptKeys(
        fcurve, original, inside, key_frames, values, samples, wanted, stride, tolerance,
        cyclic, path, index, before,
    )  # fmt: skip
    result = _kept_values(kept, frames, targets) or _kept_handles(kept)
    if result is not None:
        return result
    # 3. The fallback the user chose.
    write_keys(fcurve, original)
    if fallback == "REFINE":
        result = _refined(kept, frames, first, last)
        if result is not None:
            return result
    rewrite_range(fcurve, frames, targets, first, last)
    simplify_fcurve(fcurve, tolerance * 0.9, first, last)
    error, played = kept.measured()
    return kept.result(len(fcurve.keyframe_points), error, played, "channel")


def _kept_values(kept: _KeptKeys, frames: np.ndarray, targets: np.ndarray) -> ChannelFit | None:
    """1. The keys' own values at their frames, their own handles; None where
    that misses."""
    write_keys(kept.fcurve, _set_inside(kept.original, kept.inside, kept.values))
    error, played = kept.measured()
    if error <= kept.tolerance:
        return kept.result(kept.before, error, played, "values")
    if _keyed_on_every_frame(kept.key_frames, frames):
        # Mocap: a key on every frame holds all the motion there is; between
        # frames it plays as the source's own keys did (the half-frame
        # reference is only a cubic through the same samples).
        at_frames = float(np.abs(played[:: kept.stride] - targets).max())
        if at_frames <= kept.tolerance:
            return kept.result(kept.before, at_frames, played, "values")
    return None


def _kept_handles(kept: _KeptKeys) -> ChannelFit | None:
    """2. Least-squares handles (Bezier keys only), values kept; None where
    that misses (or the keys are not all Bezier)."""
    bezier = enum_value("interpolation", "BEZIER")
    if not (kept.original["interpolation"][kept.inside] == bezier).all():
        return None
    if len(kept.key_frames) <= 1:
        return None
    samples, wanted, key_frames = kept.samples, kept.wanted, kept.key_frames
    span = (samples >= key_frames[0]) & (samples <= key_frames[-1])
    curve = fit(key_frames, samples[span], wanted[span], values=kept.values, periodic=kept.cyclic)
    write_keys(kept.fcurve, _set_inside(kept.original, kept.inside, kept.values, curve.handles()))
    error, played = kept.measured()
    if error > kept.tolerance:
        return None
    if _restores(kept.path):
        error, played = kept.restored()
    return kept.result(kept.before, error, played, "handles")


def _refined(kept: _KeptKeys, frames: np.ndarray, first: float, last: float) -> ChannelFit | None:
    """3. REFINE: the fewest extra keys where the error is largest; None (the
    original keys back) where that misses."""
    fcurve, tolerance = kept.fcurve, kept.tolerance
    knots = np.unique(np.concatenate([[first, last], kept.key_frames]))
    # A cycle's ends share their slope where that stays within tolerance; else
    # they share their value only.
    for periodic in (True, False) if kept.cyclic else (False,):
        curve = refine_spans(
            knots, kept.samples, kept.wanted, tolerance * 0.9, candidates=frames, periodic=periodic
        )
        write_curve(fcurve, curve, first, last)
        error, played = kept.measured()
        if error <= tolerance and _restores(kept.path):
            error, played = kept.restored()
        if error <= tolerance:
            return kept.result(len(fcurve.keyframe_points), error, played, "refine")
        write_keys(fcurve, kept.original)
    return None
