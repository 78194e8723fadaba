"""F-curves evaluated in bulk, as Blender's ``fcurve_eval_keyframes`` does.

Many F-curves at many times in one call: keyframes (Bezier segments with
Blender's handle correction and cubic solve, linear, constant and the Penner
easings), constant or linear extrapolation, and the Cycles modifier (repeat,
repeat with offset, mirror; counts before and after). Blender evaluates in
float32 (the cubic's roots in float64); so does this module, operation for
operation, so that its values are Blender's to the float32 ulp (sine, power
and the like may round differently in the last place).

Times are frames (scene time); values are the curves' own units. Shapes: n
curves, T times; keys concatenated over the curves (K in all).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

F32 = np.float32
#: float32 values, one per sample (the easings' arguments, as Blender's easing.c takes them)
Samples = np.ndarray

#: Interpolation types, as kernel codes (Blender's ``Keyframe.interpolation``).
INTERPOLATIONS = (
    "CONSTANT",
    "LINEAR",
    "BEZIER",
    "SINE",
    "QUAD",
    "CUBIC",
    "QUART",
    "QUINT",
    "EXPO",
    "CIRC",
    "BACK",
    "BOUNCE",
    "ELASTIC",
)
#: Easing modes (``Keyframe.easing``); AUTO is ease-out for BACK, BOUNCE and
#: ELASTIC, ease-in for the others.
EASINGS = ("AUTO", "EASE_IN", "EASE_OUT", "EASE_IN_OUT")
#: Cycles modifier modes before and after the keys (``FModifierCycles.mode_*``).
CYCLE_MODES = ("NONE", "REPEAT", "REPEAT_OFFSET", "MIRROR")
#: Extrapolation of the curve outside its keys (``FCurve.extrapolation``).
EXTRAPOLATIONS = ("CONSTANT", "LINEAR")

_CODE = {name: i for i, name in enumerate(INTERPOLATIONS)}
_EASE_IN, _EASE_OUT, _EASE_IN_OUT = 1, 2, 3
#: Blender's key-match threshold of the binary search (``0.0001``) and its
#: "on the key" epsilon.
_THRESHOLD = F32(0.0001)
_ON_KEY = F32(1e-8)
_SMALL = F32(-1.0e-10)
_ONE_PLUS = F32(1.000001)
_FLT_EPSILON = F32(np.finfo(np.float32).eps)


@dataclass(frozen=True)
class Curves:
    """n F-curves' keys, concatenated curve after curve (K keys in all).

    Attributes:
        starts: (n + 1,) where each curve's keys begin (the last: K).
        co, left, right: (K, 2) float32 key and handle points (frame, value).
        interpolation: (K,) codes into ``INTERPOLATIONS``; easing: (K,) into
            ``EASINGS``; back, amplitude, period: (K,) float32 easing settings.
        extrapolation: (n,) codes into ``EXTRAPOLATIONS``.
        cycles: (n, 4) int: mode before, count before, mode after, count after
            (modes into ``CYCLE_MODES``; count 0: endless); all 0 without a
            Cycles modifier.
    """

    starts: np.ndarray
    co: np.ndarray
    left: np.ndarray
    right: np.ndarray
    interpolation: np.ndarray
    easing: np.ndarray
    back: np.ndarray
    amplitude: np.ndarray
    period: np.ndarray
    extrapolation: np.ndarray
    cycles: np.ndarray

    def __len__(self) -> int:
        return len(self.starts) - 1


def evaluate(curves: Curves, times: np.ndarray) -> np.ndarray:
    """(n, T) float32 values of every curve at every time (T,) in frames.

    Every curve needs at least one key."""
    times = np.asarray(times, dtype=F32)
    n, t = len(curves), len(times)
    counts = np.diff(curves.starts)
    if (counts < 1).any():
        raise ValueError("every curve needs a key")
    first = curves.starts[:-1]
    last = curves.starts[1:] - 1
    evaltime, offset = _cycles_time(curves, first, last, np.broadcast_to(times, (n, t)))
    # Per (curve, time): the first key after the time (Blender's binary search).
    after = np.empty((n, t), dtype=np.int64)
    for c in range(n):
        keys = curves.co[first[c] : last[c] + 1, 0]
        after[c] = first[c] + np.searchsorted(keys, evaltime[c], side="right")
    values = _keyframes(curves, first[:, None], last[:, None], counts[:, None], evaltime, after)
    return values + offset


def _cycles_time(curves: Curves, first: np.ndarray, last: np.ndarray, evaltime: np.ndarray):
    """The time each curve is evaluated at (n, T) and the value offset a
    repeat with offset adds (``fcm_cycles_time``)."""
    evaltime = evaltime.astype(F32)
    offset = np.zeros_like(evaltime)
    if not curves.cycles.any():
        return evaltime, offset
    x0 = curves.co[first, 0][:, None]
    y0 = curves.co[first, 1][:, None]
    xl = curves.co[last, 0][:, None]
    yl = curves.co[last, 1][:, None]
    before = (evaltime < x0) & (curves.cycles[:, 0, None] != 0)
    after = ~before & (evaltime > xl) & (curves.cycles[:, 2, None] != 0)
    side = np.where(before, F32(-1), np.where(after, F32(1), F32(0)))
    mode = np.where(before, curves.cycles[:, 0, None], curves.cycles[:, 2, None])
    count = np.where(before, curves.cycles[:, 1, None], curves.cycles[:, 3, None])
    ofs = np.where(before, x0, xl)
    cycdx = xl - x0
    cycdy = yl - y0
    safe = np.where(cycdx == 0, F32(1), cycdx)
    cycle = side * (evaltime - ofs) / safe
    cyct = np.fmod(evaltime - ofs, safe)
    active = (side != 0) & (cycdx != 0) & ~((count != 0) & (cycle > count))
    ratio = (evaltime - ofs) / safe
    cycyofs = np.where(side < 0, np.floor(ratio), np.ceil(ratio)).astype(F32) * cycdy
    mirror = mode == 3
    odd = cycle.astype(np.int64) % 2 == 1
    odd_next = (cycle + F32(1)).astype(np.int64) % 2 == 1
    at_start = np.where(side == 1, xl, x0)
    at_start = np.where(mirror & odd, np.where(side == 1, x0, xl), at_start)
    reversed_ = np.where(side < 0, x0 - cyct, xl - cyct)
    new = np.where(cyct == 0, at_start, np.where(mirror & odd_next, reversed_, x0 + cyct))
    new = np.where(new < x0, new + cycdx, new)
    offset = np.where(active & (mode == 2), cycyofs, F32(0)).astype(F32)
    return np.where(active, new, evaltime).astype(F32), offset


def _keyframes(
    curves: Curves,
    first: np.ndarray,
    last: np.ndarray,
    counts: np.ndarray,
    evaltime: np.ndarray,
    after: np.ndarray,
) -> np.ndarray:
    """``fcurve_eval_keyframes`` at (n, T) times, ``after`` the first key past each."""
    co = curves.co
    x_first, x_last = co[first, 0], co[last, 0]
    out = np.empty(evaltime.shape, dtype=F32)
    early = evaltime <= x_first
    late = ~early & (x_last <= evaltime)
    inside = ~early & ~late
    if early.any():
        f = np.broadcast_to(first, evaltime.shape)[early]
        out[early] = _extrapolate(curves, f, f + 1, counts, evaltime, early, left=True)
    if late.any():
        f = np.broadcast_to(last, evaltime.shape)[late]
        out[late] = _extrapolate(curves, f, f - 1, counts, evaltime, late, left=False)
    if inside.any():
        out[inside] = _interpolate(curves, after[inside] - 1, after[inside], evaltime[inside])
    return out


def _extrapolate(
    curves: Curves,
    end: np.ndarray,
    neighbour: np.ndarray,
    counts: np.ndarray,
    evaltime: np.ndarray,
    mask: np.ndarray,
    left: bool,
):
    """``fcurve_eval_keyframes_extrapolate`` at the masked times."""
    c = np.nonzero(mask)[0]
    time = evaltime[mask]
    x, y = curves.co[end, 0], curves.co[end, 1]
    ipo = curves.interpolation[end]
    constant = (ipo == _CODE["CONSTANT"]) | (curves.extrapolation[c] == 0)
    single = np.broadcast_to(counts, mask.shape)[mask] == 1
    dx = x - time
    # Linear keys extend towards their neighbour key.
    nb = np.where(single, end, neighbour)
    fac_lin = curves.co[nb, 0] - x
    safe_lin = np.where(fac_lin == 0, F32(1), fac_lin)
    linear = y - ((curves.co[nb, 1] - y) / safe_lin) * dx
    linear = np.where(single | (fac_lin == 0), y, linear)
    # The others along their outer handle.
    handle = curves.left[end] if left else curves.right[end]
    fac = x - handle[:, 0]
    safe = np.where(fac == 0, F32(1), fac)
    along = np.where(fac == 0, y, y - ((y - handle[:, 1]) / safe) * dx)
    value = np.where(ipo == _CODE["LINEAR"], linear, along)
    return np.where(constant, y, value).astype(F32)


def _interpolate(
    curves: Curves, prev: np.ndarray, nxt: np.ndarray, evaltime: np.ndarray
) -> np.ndarray:
    """``fcurve_eval_keyframes_interpolate`` for times strictly between the
    first and last keys: ``prev`` and ``nxt`` the keys around each time."""
    co = curves.co
    px, py = co[prev, 0], co[prev, 1]
    nx, ny = co[nxt, 0], co[nxt, 1]
    # On a key (within the binary search's threshold, or "on" the next one).
    on_prev = np.abs(evaltime - px) <= _THRESHOLD
    on_next = (np.abs(evaltime - nx) <= _THRESHOLD) | (np.abs(nx - evaltime) < _ON_KEY)
    begin, change = py, ny - py
    duration, time = nx - px, evaltime - px
    ipo = curves.interpolation[prev]
    with np.errstate(all="ignore"):
        out = _segments(curves, prev, nxt, evaltime, ipo, (begin, change, duration, time))
    out = np.where(duration == 0, py, out)
    out = np.where(on_next, ny, out)
    return np.where(on_prev, py, out).astype(F32)


def _segments(
    curves: Curves,
    prev: np.ndarray,
    nxt: np.ndarray,
    evaltime: np.ndarray,
    ipo: np.ndarray,
    segment: np.ndarray,
) -> np.ndarray:
    """Values inside the segments, by the interpolation of their first key."""
    co = curves.co
    begin, change, duration, time = segment
    out = np.where(ipo == _CODE["CONSTANT"], begin, F32(0)).astype(F32)
    for code in np.unique(ipo):
        if code == _CODE["CONSTANT"]:
            continue
        m = ipo == code
        if code == _CODE["LINEAR"]:
            out[m] = change[m] * time[m] / duration[m] + begin[m]
        elif code == _CODE["BEZIER"]:
            out[m] = _bezier(
                co[prev[m]], curves.right[prev[m]], curves.left[nxt[m]], co[nxt[m]], evaltime[m]
            )
        else:
            settings = (curves.back[prev[m]], curves.amplitude[prev[m]], curves.period[prev[m]])
            out[m] = _ease(
                INTERPOLATIONS[code],
                curves.easing[prev[m]],
                time[m],
                begin[m],
                change[m],
                duration[m],
                *settings,
            )
    return out


# -- Bezier segments ----------------------------------------------------------------------


def _bezier(
    v1: np.ndarray, v2: np.ndarray, v3: np.ndarray, v4: np.ndarray, evaltime: np.ndarray
) -> np.ndarray:
    """Values (m,) of Bezier segments (key, its right handle, the next key's
    left handle, the next key; (m, 2) each) at ``evaltime`` (m,)."""
    v1, v2, v3, v4 = (np.array(v, dtype=F32) for v in (v1, v2, v3, v4))
    flat = (
        (np.abs(v1[:, 1] - v4[:, 1]) < _FLT_EPSILON)
        & (np.abs(v2[:, 1] - v3[:, 1]) < _FLT_EPSILON)
        & (np.abs(v3[:, 1] - v4[:, 1]) < _FLT_EPSILON)
    )
    correct_bezpart(v1, v2, v3, v4)
    t, found = find_zero(evaltime, v1[:, 0], v2[:, 0], v3[:, 0], v4[:, 0])
    value = bezier_y(v1[:, 1], v2[:, 1], v3[:, 1], v4[:, 1], t)
    value = np.where(found, value, F32(0))
    return np.where(flat, v1[:, 1], value).astype(F32)


def correct_bezpart(v1: np.ndarray, v2: np.ndarray, v3: np.ndarray, v4: np.ndarray) -> None:
    """Shorten handles (m, 2) ``v2`` and ``v3`` in place so that neither reaches
    past the other key in time (``BKE_fcurve_correct_bezpart``)."""
    h1 = v1 - v2
    h2 = v4 - v3
    length = v4[:, 0] - v1[:, 0]
    len1 = np.abs(h1[:, 0])
    len2 = np.abs(h2[:, 0])
    some = (len1 + len2) != F32(0)
    for v, h, near, span in ((v2, h1, v1, len1), (v3, h2, v4, len2)):
        fix = some & (span > length)
        if fix.any():
            fac = (length[fix] / span[fix])[:, None]
            v[fix] = near[fix] - fac * h[fix]


def _cube_root(d: np.ndarray) -> np.ndarray:
    """Blender's ``sqrt3d``: a real cube root through exp and log (float64)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.exp(np.log(np.abs(d)) / 3.0)
    return np.where(d == 0, 0.0, np.where(d < 0, -root, root))


def find_zero(
    x: np.ndarray | float, q0: np.ndarray, q1: np.ndarray, q2: np.ndarray, q3: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The Bezier parameter (m,) float32 where the segment's time (control
    times q0..q3, (m,) each) is ``x``, Blender's ``findzero``: its first root
    in [-1e-10, 1.000001] in the order ``solve_cubic`` gives them, and (m,)
    whether there is one."""
    x, q0, q1, q2, q3 = (np.asarray(v, dtype=F32) for v in (x, q0, q1, q2, q3))
    c0 = (q0 - x).astype(float)
    c1 = (F32(3) * (q1 - q0)).astype(float)
    c2 = (F32(3) * (q0 - F32(2) * q1 + q2)).astype(float)
    c3 = (q3 - q0 + F32(3) * (q1 - q2)).astype(float)
    return _solve_cubic(c0, c1, c2, c3)


def _first_valid(candidates: Sequence[np.ndarray]):
    """The first of the candidate roots (list of ((m,) float32, (m,) usable))
    that lies in range, and whether any does."""
    root = np.zeros(len(candidates[0][0]), dtype=F32)
    found = np.zeros(len(root), dtype=bool)
    for value, usable in candidates:
        ok = usable & ~found & (value >= _SMALL) & (value <= _ONE_PLUS)
        root = np.where(ok, value, root)
        found |= ok
    return root, found


def _solve_cubic(c0: np.ndarray, c1: np.ndarray, c2: np.ndarray, c3: np.ndarray):
    """Blender's ``solve_cubic`` of c0 + c1 t + c2 t^2 + c3 t^3 (float64 (m,)
    coefficients): its first root in range as float32, and whether found."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        cubic = c3 != 0.0
        s3 = np.where(cubic, c3, 1.0)
        a = c2 / s3 / 3
        b = c1 / s3
        c = c0 / s3
        p = b / 3 - a * a
        q = (2 * a * a * a - a * b + c) / 2
        d = q * q + p * p * p
        t_pos = np.sqrt(np.where(d > 0, d, 0.0))
        one = (_cube_root(-q + t_pos) + _cube_root(-q - t_pos) - a).astype(F32)
        t_zero = _cube_root(-q)
        phi = np.arccos(-q / np.sqrt(-(p * p * p)))
        tt = np.sqrt(-p)
        pc = np.cos(phi / 3)
        qc = np.sqrt(3 - 3 * pc * pc)
        # The quadratic and linear cases (c3 == 0).
        qa, qb, qc0 = c2, c1, c0
        disc = qb * qb - 4 * qa * qc0
        sq = np.sqrt(np.where(disc > 0, disc, 0.0))
        two_a = np.where(qa != 0, 2 * qa, 1.0)
        lin_b = np.where(qb != 0, qb, 1.0)
    positive, zero, negative = cubic & (d > 0), cubic & (d == 0), cubic & (d < 0)
    quad = ~cubic & (qa != 0)
    linear = ~cubic & (qa == 0) & (qb != 0)
    constant = ~cubic & (qa == 0) & (qb == 0) & (qc0 == 0)
    candidates = [
        (one, positive),
        ((2 * t_zero - a).astype(F32), zero),
        ((-t_zero - a).astype(F32), zero),
        ((2 * tt * pc - a).astype(F32), negative),
        ((-tt * (pc + qc) - a).astype(F32), negative),
        ((-tt * (pc - qc) - a).astype(F32), negative),
        (((-qb - sq) / two_a).astype(F32), quad & (disc > 0)),
        (((-qb + sq) / two_a).astype(F32), quad & (disc > 0)),
        ((-qb / two_a).astype(F32), quad & (disc == 0)),
        ((-qc0 / lin_b).astype(F32), linear),
        (np.zeros(len(c0), dtype=F32), constant),
    ]
    return _first_valid(candidates)


def bezier_y(
    f1: np.ndarray, f2: np.ndarray, f3: np.ndarray, f4: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Blender's ``berekeny``: the cubic through values f1..f4 at parameters t (float32)."""
    f1, f2, f3, f4, t = (np.asarray(v, dtype=F32) for v in (f1, f2, f3, f4, t))
    c0 = f1
    c1 = F32(3) * (f2 - f1)
    c2 = F32(3) * (f1 - F32(2) * f2 + f3)
    c3 = f4 - f1 + F32(3) * (f2 - f3)
    return c0 + t * c1 + t * t * c2 + t * t * t * c3


# -- Easing (Robert Penner's equations, as Blender's BLI_easing) --------------------------


def _ease(
    name: str,
    easing: np.ndarray,
    time: np.ndarray,
    begin: np.ndarray,
    change: np.ndarray,
    duration: np.ndarray,
    back: np.ndarray,
    amplitude: np.ndarray,
    period: np.ndarray,
):
    """Values (m,) of easing segments of type ``name``, per segment's easing mode."""
    auto_out = name in ("BACK", "BOUNCE", "ELASTIC")
    mode = np.where(easing == 0, _EASE_OUT if auto_out else _EASE_IN, easing)
    out = np.empty(len(time), dtype=F32)
    for code, function in zip((_EASE_IN, _EASE_OUT, _EASE_IN_OUT), _EASE[name], strict=True):
        m = mode == code
        if not m.any():
            continue
        args = [time[m], begin[m], change[m], duration[m]]
        if name == "BACK":
            args.append(back[m])
        elif name == "ELASTIC":
            args += [amplitude[m], period[m]]
        with np.errstate(all="ignore"):
            out[m] = function(*(a.astype(F32) for a in args))
    return out


def _halves(t: np.ndarray, first: np.ndarray, second: np.ndarray):
    return np.where(t < F32(1), first, second)


def _back_in(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, s: np.ndarray):
    t = t / d
    return c * t * t * ((s + F32(1)) * t - s) + b


def _back_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, s: np.ndarray):
    t = t / d - F32(1)
    return c * (t * t * ((s + F32(1)) * t + s) + F32(1)) + b


def _back_in_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, s: np.ndarray):
    s = s * F32(1.525)
    t = t / (d / F32(2))
    t2 = t - F32(2)
    first = c / F32(2) * (t * t * ((s + F32(1)) * t - s)) + b
    second = c / F32(2) * (t2 * t2 * ((s + F32(1)) * t2 + s) + F32(2)) + b
    return _halves(t, first, second)


def _bounce_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / d
    k = F32(7.5625)
    third = F32(1) / F32(2.75)
    bounds = (third, F32(2) / F32(2.75), F32(2.5) / F32(2.75))
    pieces = [c * (k * t * t) + b]
    for shift, lift in ((1.5, 0.75), (2.25, 0.9375), (2.625, 0.984375)):
        s = t - F32(shift) / F32(2.75)
        pieces.append(c * ((k * s) * s + F32(lift)) + b)
    piece = np.searchsorted(np.array(bounds, dtype=F32), t, side="right")
    return np.choose(piece, pieces)


def _bounce_in(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    return c - _bounce_out(d - t, F32(0), c, d) + b


def _bounce_in_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    first = _bounce_in(t * F32(2), F32(0), c, d) * F32(0.5) + b
    second = _bounce_out(t * F32(2) - d, F32(0), c, d) * F32(0.5) + c * F32(0.5) + b
    return np.where(t < d / F32(2), first, second)


def _circ_in(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / d
    return -c * (np.sqrt(F32(1) - t * t) - F32(1)) + b


def _circ_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / d - F32(1)
    return c * np.sqrt(F32(1) - t * t) + b


def _circ_in_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / (d / F32(2))
    t2 = t - F32(2)
    first = -c / F32(2) * (np.sqrt(F32(1) - t * t) - F32(1)) + b
    second = c / F32(2) * (np.sqrt(F32(1) - t2 * t2) + F32(1)) + b
    return _halves(t, first, second)


def _power_in(n: int):
    """``change * time * time ... + begin``, n factors of time, left to right."""

    def ease(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
        t = t / d
        out = c
        for _ in range(n):
            out = out * t
        return out + b

    return ease


def _cubic_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / d - F32(1)
    return c * (t * t * t + F32(1)) + b


def _cubic_in_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / (d / F32(2))
    t2 = t - F32(2)
    return _halves(t, c / F32(2) * t * t * t + b, c / F32(2) * (t2 * t2 * t2 + F32(2)) + b)


def _quad_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / d
    return -c * t * (t - F32(2)) + b


def _quad_in_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / (d / F32(2))
    t2 = t - F32(1)
    return _halves(t, c / F32(2) * t * t + b, -c / F32(2) * (t2 * (t2 - F32(2)) - F32(1)) + b)


def _quart_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / d - F32(1)
    return -c * (t * t * t * t - F32(1)) + b


def _quart_in_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / (d / F32(2))
    t2 = t - F32(2)
    first = c / F32(2) * t * t * t * t + b
    return _halves(t, first, -c / F32(2) * (t2 * t2 * t2 * t2 - F32(2)) + b)


def _quint_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / d - F32(1)
    return c * (t * t * t * t * t + F32(1)) + b


def _quint_in_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    t = t / (d / F32(2))
    t2 = t - F32(2)
    first = c / F32(2) * t * t * t * t * t + b
    return _halves(t, first, c / F32(2) * (t2 * t2 * t2 * t2 * t2 + F32(2)) + b)


def _sin(x: np.ndarray | float):
    """sinf: float64 sine rounded to float32 (glibc's sinf is correctly rounded;
    NumPy's float32 sine is not)."""
    return np.sin(x.astype(float)).astype(F32)


def _cos(x: np.ndarray | float):
    return np.cos(x.astype(float)).astype(F32)


_HALF_PI = F32(np.pi / 2)
_PI = F32(np.pi)
_TWO_PI = F32(2) * _PI


def _sine_in(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    return -c * _cos(t / d * _HALF_PI) + c + b


def _sine_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    return c * _sin(t / d * _HALF_PI) + b


def _sine_in_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    return -c / F32(2) * (_cos(_PI * t / d) - F32(1)) + b


_POW_MIN = F32(0.0009765625)
_POW_SCALE = F32(1) / (F32(1) - _POW_MIN)


def _expo_in(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    value = c * (np.power(F32(2), F32(10) * (t / d - F32(1))) - _POW_MIN) * _POW_SCALE + b
    return np.where(t == 0, b, value)


def _expo_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    value = c * (F32(1) - (np.power(F32(2), F32(-10) * t / d) - _POW_MIN) * _POW_SCALE) + b
    return np.where(t == 0, b, value)


def _expo_in_out(t: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
    dh, ch = d / F32(2), c / F32(2)
    return np.where(t <= dh, _expo_in(t, b, ch, dh), _expo_out(t - dh, b + ch, ch, dh))


def _elastic_shape(
    time: np.ndarray,
    change: np.ndarray,
    duration: np.ndarray,
    amplitude: np.ndarray,
    period: np.ndarray,
    default_period: np.ndarray,
):
    """The shared part of the elastic easings: (s, f, amplitude) per segment."""
    period = np.where(period == 0, duration * default_period, period)
    small = (amplitude == 0) | (amplitude < np.abs(change))
    s_small = period / F32(4)
    safe_amp = np.where(amplitude == 0, F32(1), amplitude)
    s_big = period / (F32(2) * _PI) * np.arcsin(change / safe_amp)
    # elastic_blend, where the amplitude is below the change.
    f = np.ones_like(time)
    t_abs = np.abs(s_small)
    f_blend = np.where(amplitude != 0, f * (amplitude / np.abs(change)), F32(0))
    near = np.abs(time * duration) < t_abs
    ell = np.abs(time * duration) / np.where(t_abs == 0, F32(1), t_abs)
    f_blend = np.where(near, f_blend * ell + (F32(1) - ell), f_blend)
    f_blend = np.where(change != 0, f_blend, f)
    return (
        np.where(small, s_small, s_big),
        np.where(small, f_blend, f),
        np.where(small, change, amplitude),
        period,
    )


def _elastic_wave(
    time: np.ndarray, duration: np.ndarray, s: np.ndarray, amplitude: np.ndarray, period: np.ndarray
):
    return (
        amplitude
        * np.power(F32(2), F32(10) * time)
        * _sin((time * duration - s) * _TWO_PI / period)
    )


def _elastic_in(
    t: Samples, b: Samples, c: Samples, d: Samples, amplitude: Samples, period: Samples
):
    time = t / d
    end = time == F32(1)
    time = time - F32(1)
    s, f, amp, period = _elastic_shape(time, c, d, amplitude, period, F32(0.3))
    value = -f * _elastic_wave(time, d, s, amp, period) + b
    return np.where(t == 0, b, np.where(end, b + c, value))


def _elastic_out(
    t: Samples, b: Samples, c: Samples, d: Samples, amplitude: Samples, period: Samples
):
    time = t / d
    end = time == F32(1)
    time = -time
    s, f, amp, period = _elastic_shape(time, c, d, amplitude, period, F32(0.3))
    value = f * _elastic_wave(time, d, s, amp, period) + c + b
    return np.where(t == 0, b, np.where(end, b + c, value))


def _elastic_in_out(
    t: Samples, b: Samples, c: Samples, d: Samples, amplitude: Samples, period: Samples
):
    time = t / (d / F32(2))
    end = time == F32(2)
    time = time - F32(1)
    s, f, amp, period = _elastic_shape(time, c, d, amplitude, period, F32(0.3) * F32(1.5))
    first = (f * F32(-0.5)) * _elastic_wave(time, d, s, amp, period) + b
    time2 = -time
    second = (f * F32(0.5)) * _elastic_wave(time2, d, s, amp, period) + c + b
    value = np.where(time < 0, first, second)
    return np.where(t == 0, b, np.where(end, b + c, value))


#: Each easing's (ease in, ease out, ease in and out) functions, by interpolation name.
_EASE = {
    "BACK": (_back_in, _back_out, _back_in_out),
    "BOUNCE": (_bounce_in, _bounce_out, _bounce_in_out),
    "CIRC": (_circ_in, _circ_out, _circ_in_out),
    "CUBIC": (_power_in(3), _cubic_out, _cubic_in_out),
    "ELASTIC": (_elastic_in, _elastic_out, _elastic_in_out),
    "EXPO": (_expo_in, _expo_out, _expo_in_out),
    "QUAD": (_power_in(2), _quad_out, _quad_in_out),
    "QUART": (_power_in(4), _quart_out, _quart_in_out),
    "QUINT": (_power_in(5), _quint_out, _quint_in_out),
    "SINE": (_sine_in, _sine_out, _sine_in_out),
}
