"""Keys mapped exactly where the warp is affine on a control's motion.

Where the lattice moves, rotates or scales a control's motion as a whole, its
location channels become an affine function of the source's (``loc' = M loc +
d``) and its quaternion channels a linear one (``q' = N q``: a constant
rotation multiplies them). A Bezier curve mapped that way is the same curve
with its key values and handle heights mapped: the same keys at the same
frames, every handle type kept, exact between frames, no fitting. A curve may
mix others only where they share its key frames and handle frames.

The map is read from the solved channels (F frames) and used only where it
reproduces them to float precision, and the written curves are checked against
the source curves mapped the same way at every quarter frame.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..blender.actions import cycles_modifier, evaluate, is_cyclic, repeats_plainly, write_keys
from ..solve.warp import ControlSolution
from .simplify import sample_frames

#: Relative size of what a channel map may miss and still count as exact:
#: float32 round-off of captured values.
EXACT = 2e-6
#: Channel groups an affine warp maps linearly, and whether with an offset.
GROUPS = {"location": True, "rotation_quaternion": False}


def channel_map(
    original: np.ndarray, new: np.ndarray, offset: bool
) -> tuple[np.ndarray, np.ndarray] | None:
    """(M (k, k), d (k,)) with new = original @ M.T + d at every frame, for
    channels (F, k); None where no such map reproduces ``new`` exactly."""
    f = len(original)
    design = np.column_stack([original, np.ones(f)]) if offset else original
    solution, *_ = np.linalg.lstsq(design, new, rcond=None)
    miss = np.abs(design @ solution - new).max()
    scale = max(1.0, float(np.abs(new).max()), float(np.abs(original).max()))
    if not miss <= EXACT * scale:
        return None
    matrix = solution[: original.shape[1]].T
    shift = solution[-1] if offset else np.zeros(new.shape[1])
    return matrix, shift


@dataclass(frozen=True)
class SourceCurve:
    """One component's source curve and its keys as read before any write;
    ``fcurve`` None where the component has no keys (it holds its value), and
    ``outside`` where it has keys outside the baked range (no source: a map
    would move them too)."""

    fcurve: object = None
    keys: dict | None = None
    outside: bool = False

    @property
    def usable(self) -> bool:
        """Whether its keys can be mapped (it has keys, all inside the range)."""
        return self.fcurve is not None and not self.outside


UNKEYED = SourceCurve()


def _same_structure(a: dict, b: dict) -> bool:
    """Whether two curves' keys share frames, handle frames and interpolation."""
    if len(a["interpolation"]) != len(b["interpolation"]):
        return False
    return (
        np.array_equal(a["co"][0::2], b["co"][0::2])
        and np.array_equal(a["handle_left"][0::2], b["handle_left"][0::2])
        and np.array_equal(a["handle_right"][0::2], b["handle_right"][0::2])
        and np.array_equal(a["interpolation"], b["interpolation"])
    )


def affine_fits(
    solution: ControlSolution,
    components: Sequence[tuple],
    curves: dict,
    originals: dict,
    frames: np.ndarray,
    tolerance: Callable[[str, int], float],
    make_fit: Callable[..., object],
) -> dict:
    """Write exactly the components of ``solution`` that an affine warp maps.

    ``components`` are (channel, index, values) the warp changes, ``curves`` and
    ``originals`` their F-curves and their keys as read before any write (with
    whether they had keys), ``tolerance(channel, index)`` the bake's.
    ``make_fit(channel, index, keys, error)`` records one. Returns
    {(channel, index): fit} of what was written; the others are left as found.
    """
    first, last = float(frames[0]), float(frames[-1])
    checks = sample_frames(first, last)  # every frame and quarter frame
    written = {}
    changed = {(name, index) for name, index, _ in components}
    for group, offset in GROUPS.items():
        mine = sorted(i for name, i in changed if name == group)
        if not mine or group not in solution.writable:
            continue
        new = getattr(solution.channels, "location" if group == "location" else "rotation")
        old = getattr(solution.original, "location" if group == "location" else "rotation")
        found = channel_map(old, new, offset)
        if found is None:
            continue
        matrix, shift = found
        sources = _source_curves(group, old.shape[1], curves, originals, first, last)
        values_at = {k: evaluate(s.fcurve, checks) for k, s in sources.items() if s.usable}
        mapping = GroupMap(
            group, matrix, shift, old, sources, values_at, checks, tolerance, make_fit
        )
        for i in mine:
            fit = _write_mapped(mapping, i)
            if fit is not None:
                written[(group, i)] = fit
    return written


def _source_curves(
    group: str, width: int, curves: dict, originals: dict, first: float, last: float
) -> dict[int, SourceCurve]:
    """Component -> its ``SourceCurve``: ``UNKEYED`` where it has no keys, marked
    ``outside`` where it has keys outside [first, last]."""
    out = {}
    for k in range(width):
        fcurve = curves.get((group, k))
        keys, existed = originals.get((group, k), (None, False))
        if fcurve is None or not existed:
            out[k] = UNKEYED
            continue
        key_frames = keys["co"][0::2]
        inside = (key_frames >= first - 1e-4) & (key_frames <= last + 1e-4)
        out[k] = SourceCurve(fcurve, keys, outside=not inside.all())
    return out


@dataclass(frozen=True)
class GroupMap:
    """One channel group's affine map, and what writing its components needs.

    Attributes:
        group: the channel path (a key of ``GROUPS``).
        matrix: (k, k) M and shift: (k,) d of ``new = M old + d`` per frame.
        old: (F, k) the source channels the map was read from.
        sources: component -> its ``SourceCurve``.
        values_at: component -> (S,) its usable source curve at ``checks``.
        checks: (S,) the frames and quarter frames written curves are checked at.
        tolerance: ``tolerance(channel, index)``, the bake's.
        make_fit: ``make_fit(channel, index, keys, error)`` records one.
    """

    group: str
    matrix: np.ndarray
    shift: np.ndarray
    old: np.ndarray
    sources: dict[int, SourceCurve]
    values_at: dict[int, np.ndarray]
    checks: np.ndarray
    tolerance: Callable[[str, int], float]
    make_fit: Callable


def _write_mapped(mapping: GroupMap, i: int):
    """Component i's curve as row i of the map applied to the source curves
    (plus its shift), written and checked; None (nothing changed) where it cannot be."""
    group, row, old, sources = mapping.group, mapping.matrix[i], mapping.old, mapping.sources
    values_at, checks, tolerance = mapping.values_at, mapping.checks, mapping.tolerance
    own = sources.get(i, UNKEYED)
    if not own.usable:
        return None
    fcurve, keys = own.fcurve, own.keys
    constant = mapping.shift[i]
    mixed = []
    for k, weight in enumerate(row):
        if abs(weight) <= 1e-12 and k != i:
            continue
        source = sources[k]
        if source.outside:
            return None
        if source.fcurve is None:  # an unkeyed component holds its value
            if np.ptp(old[:, k]) > EXACT * max(1.0, abs(old[0, k])):
                return None
            constant += weight * old[0, k]
        elif not _same_structure(keys, source.keys):
            return None
        else:
            mixed.append((weight, source.keys, k))
    # A plain cycle mixed with one that repeats with an offset (a travel) repeats
    # with an offset too: x'(t + P) = x'(t) + weight * offset.
    cycles = cycles_modifier(fcurve)
    modes = None
    travels = any(
        abs(weight) > 1e-12
        and is_cyclic(sources[k].fcurve)
        and not repeats_plainly(sources[k].fcurve)
        for weight, _, k in mixed
    )
    if cycles is not None and repeats_plainly(fcurve) and travels:
        modes = cycles.mode_before, cycles.mode_after
        cycles.mode_before = cycles.mode_after = "REPEAT_OFFSET"
    new_keys = {name: values.copy() for name, values in keys.items()}
    for attribute in ("co", "handle_left", "handle_right"):
        heights = np.full(len(keys["interpolation"]), constant, dtype=float)
        for weight, source_keys, _ in mixed:
            heights += weight * source_keys[attribute][1::2].astype(float)
        new_keys[attribute][1::2] = heights
    expected = constant + sum(weight * values_at[k] for weight, _, k in mixed)
    write_keys(fcurve, new_keys)
    error = float(np.abs(evaluate(fcurve, checks) - expected).max())
    scale = max(1.0, float(np.abs(expected).max()))
    if not error <= min(tolerance(group, i), 1e-5 * scale):
        if modes is not None:
            cycles.mode_before, cycles.mode_after = modes
        write_keys(fcurve, keys)
        return None
    return mapping.make_fit(group, i, len(keys["interpolation"]), error)
