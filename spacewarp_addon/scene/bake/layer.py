"""The warp as a layer: a bake onto an NLA track of its own, over the source.

Each warped object plays, from the bottom up:
- ``Spacewarp Base``: one REPLACE strip of constant keys holding the source
  pose of the channels a layer animates that the source never keyed (without
  it Blender would give them their default value under the layer, or leave
  them at their last value when the layer is muted); only where there are
  such channels, and right over the source where a later layer needs it first
  (Blender adds a track over another only; the source keys none of them);
- ``Spacewarp Source``: the source action, untouched, in a REPLACE strip that
  spans the scene's range (a strip plays its action's frame range only, so a
  cyclic source keeps cycling);
- one track per lattice (``Spacewarp``, or ``Spacewarp <lattice>`` when there
  are several), in the order baked, holding one COMBINE strip whose action
  holds the warp's change over the baked frames (the source alone outside).

Blender's COMBINE (``nla_combine_value``, ``nla_combine_quaternion`` in
anim_sys.cc): location, Euler and axis-angle values add ``influence * value``,
scale multiplies by ``value ** influence``, quaternions give
``normalize(lower) @ normalize(value) ** influence``. So the change is
``warped - lower``, ``warped / lower`` and ``normalize(lower)^-1 @
normalize(warped)`` (kept with w >= 0: the power of the other sign turns the
long way round).

The warped channels are written by the ordinary bake into a working copy of
the source played on top, every layer muted (so at influence 1, alone, the
layer gives what a bake into the action gives, and each layer's change is its
own warp's of the source, whatever the others' influence); the change is
then fitted in the same mode, within a tolerance far below the bake's, and
the working copy removed. An All Frames bake (without simplify) keys every
frame: there the working copy itself becomes the change, each key's value
turned into the change at its frame, so its curves are written once (a layer
bake then costs about what an Action bake does).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass, field

import bpy

import numpy as np
from bpy_extras.anim_utils import action_get_channelbag_for_slot

from ...kernel.errors import InputError
from ...kernel.piecewise import Piecewise, as_keys, union_knots
from ..blender import compat
from ..blender.actions import copy_cycles, enum_value, evaluate, is_cyclic, read_keys, write_keys
from ..blender.controls import TRANSFORM_CHANNELS, ControlRef
from ..feet.plants import plant_setup_of
from ..solve.warp import WarpSolution
from ._keyfit import keep_keys, new_channel, write_every_frame
from .curves import BakeReport, BakeSettings, bake_steps
from .sources import ensure_sources

#: On a layer action: the Spacewarp lattice object whose warp it holds.
LAYER_KEY = "spacewarp_layer"
#: On a base action: the object whose source pose it holds.
BASE_KEY = "spacewarp_base"
#: On a layer action: the name Spacewarp gave its track (another is the animator's).
NAMED_KEY = "spacewarp_track_name"
LAYER_TRACK = "Spacewarp"
SOURCE_TRACK = "Spacewarp Source"
BASE_TRACK = "Spacewarp Base"

#: The change is fitted this far below the bake's tolerance: at influence 1 the
#: layer plays what a bake into the action plays, not merely within tolerance.
LOCATION_SHARE = 1e-6  # of the lattice diagonal
ROTATION_DEGREES = 0.001


# -- Finding the tracks -------------------------------------------------------------


def _action_of(track: bpy.types.NlaTrack):
    return track.strips[0].action if len(track.strips) else None


def layer_lattice(track: bpy.types.NlaTrack) -> bpy.types.Object | None:
    """The lattice object whose layer ``track`` holds, or None."""
    action = _action_of(track)
    return action.get(LAYER_KEY) if action is not None else None


def find_layer(owner: bpy.types.Object, lattice: bpy.types.Object) -> bpy.types.NlaTrack | None:
    """``owner``'s track of ``lattice``'s layer (by its action's reference to
    the lattice, whatever the track is called), or None."""
    return next((t for t in layer_tracks(owner) if layer_lattice(t) == lattice), None)


@contextlib.contextmanager
def sources_only(objects: Sequence[bpy.types.Object] | None = None) -> Iterator[None]:
    """Within the block every Spacewarp layer track of ``objects`` (default:
    every object) muted, so the scene plays the sources: what a lattice
    captures, as each layer's change is measured against the source."""
    muted = []
    for owner in bpy.data.objects if objects is None else objects:
        for track in layer_tracks(owner):
            muted.append((track, track.mute))
            track.mute = True
    try:
        yield
    finally:
        for track, mute in muted:
            track.mute = mute


def layer_tracks(owner: bpy.types.Object) -> list:
    """The Spacewarp layer tracks of ``owner``, bottom first."""
    adt = owner.animation_data
    if adt is None:
        return []
    return [t for t in adt.nla_tracks if layer_lattice(t) is not None]


def _named(owner: bpy.types.Object, name: str):
    adt = owner.animation_data
    if adt is None:
        return None
    return next((t for t in adt.nla_tracks if t.name == name and len(t.strips) <= 1), None)


def source_track(owner: bpy.types.Object) -> bpy.types.NlaTrack | None:
    """The track that plays ``owner``'s source under its layers, or None."""
    return _named(owner, SOURCE_TRACK)


def lattice_layers(lattice: bpy.types.Object) -> list[tuple]:
    """(owner, track) of every layer of Spacewarp lattice ``lattice``."""
    found = []
    for owner in bpy.data.objects:
        found.extend((owner, t) for t in layer_tracks(owner) if layer_lattice(t) == lattice)
    return found


def _ours(owner: bpy.types.Object) -> set:
    tracks = set(layer_tracks(owner))
    for name in (SOURCE_TRACK, BASE_TRACK):
        track = _named(owner, name)
        if track is not None:
            tracks.add(track)
    return tracks


def problem(
    lattice: bpy.types.Object, owners: Sequence[bpy.types.Object], target: str
) -> str | None:
    """Why a bake with ``target`` ('ACTION' or 'LAYER') cannot run on ``owners``,
    or None."""
    if target != "LAYER":
        for owner in owners:
            tracks = layer_tracks(owner)
            if tracks:
                names = ", ".join(f"'{t.name}'" for t in tracks)
                return (
                    f"'{owner.name}' plays its source under Spacewarp layers ({names}): "
                    "bake as a layer, or apply or revert them first"
                )
        return None
    for owner in owners:
        adt = owner.animation_data
        if source_track(owner) is None and (adt is None or adt.action is None):
            return f"'{owner.name}' has no action to lay the warp over"
        ours = _ours(owner)
        for track in adt.nla_tracks:
            if track not in ours and len(track.strips):
                return (
                    f"'{owner.name}' plays NLA strip '{track.strips[0].name}' (track "
                    f"'{track.name}'): a layer goes over one action; bake the NLA stack "
                    "into one action first"
                )
    return None


# -- Channel values and the COMBINE math ----------------------------------------------


def _family(data_path: str) -> str:
    return data_path.rsplit(".", 1)[-1]


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(S, 4) Hamilton products of (S, 4) w, x, y, z quaternions."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def _normalized(q: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(norm > 0, q / np.where(norm > 0, norm, 1.0), [1.0, 0.0, 0.0, 0.0])


def _qpow(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Blender's ``pow_qt_fl_normalized`` of unit quaternions (S, 4) by (S,)."""
    angle = t * np.arccos(np.clip(q[:, 0], -1.0, 1.0))
    axis = q[:, 1:]
    length = np.linalg.norm(axis, axis=1, keepdims=True)
    axis = np.where(length > 0, axis / np.where(length > 0, length, 1.0), 0.0)
    return np.column_stack([np.cos(angle), axis * np.sin(angle)[:, None]])


def combine(family: str, lower: np.ndarray, value: np.ndarray, influence: np.ndarray) -> np.ndarray:
    """What Blender's COMBINE blend gives from ``lower`` and a strip's ``value``
    ((S,) per component, (S, 4) for quaternions) at ``influence`` (S,)."""
    influence = np.broadcast_to(np.asarray(influence, float), (len(lower),))
    if family == "rotation_quaternion":
        return _qmul(_normalized(lower), _qpow(_normalized(value), influence))
    if family == "scale":
        return lower * np.power(value, influence)
    return lower + value * influence


def change(family: str, lower: np.ndarray, warped: np.ndarray) -> np.ndarray:
    """The strip value that COMBINE at influence 1 turns ``lower`` into ``warped``."""
    if family == "rotation_quaternion":
        inverse = _normalized(lower) * np.array([1.0, -1.0, -1.0, -1.0])
        delta = _qmul(inverse, _normalized(warped))
        return delta * np.where(delta[:, :1] < 0, -1.0, 1.0)
    if family == "scale":
        safe = np.where(lower == 0, 1.0, lower)
        return np.where(lower == 0, 1.0, warped / safe)
    return warped - lower


def _strip_influence(strip: bpy.types.NlaStrip, samples: np.ndarray) -> np.ndarray:
    fcurve = strip.fcurves.find("influence") if strip.use_animated_influence else None
    if fcurve is not None and len(fcurve.keyframe_points):
        return evaluate(fcurve, samples)
    return np.full(len(samples), strip.influence if strip.use_animated_influence else 1.0)


def _bag(action: bpy.types.Action, slot: bpy.types.ActionSlot):
    return action_get_channelbag_for_slot(action, slot)


def _curve(bag: bpy.types.ActionChannelbag, data_path: str, index: int):
    if bag is None:
        return None
    fcurve = bag.fcurves.find(data_path, index=index)
    return fcurve if fcurve is not None and len(fcurve.keyframe_points) else None


def _width(family: str) -> int:
    return 4 if family in ("rotation_quaternion", "rotation_axis_angle") else 3


# -- One object's layer, from preparation to the finished track -------------------------


@dataclass
class _Layer:
    """One warped object during a layer bake: what was changed to bake it, to
    finish the layer or put everything back."""

    owner: object
    lattice: object
    source: object
    slot: object
    span: tuple
    base_values: dict  # (data_path, index) -> the source pose's value
    fresh: bool = False  # the first layer: the source was the active action
    made: list = field(default_factory=list)  # tracks made for this bake
    muted: list = field(default_factory=list)  # (track, mute before)
    old: object = None  # this lattice's earlier track
    work: object = None  # the working copy of the source the bake writes into
    track: object = None  # the new layer's track, once finished
    change: object = None  # the new layer's action, once made
    _work_bag: object = None
    _source_bag: object = None

    def work_bag(self):
        """The working copy's channelbag (looked up once: a bake asks often)."""
        if self._work_bag is None:
            self._work_bag = _bag(self.work, self.work.slots.get(self.slot.identifier))
        return self._work_bag

    def source_bag(self):
        if self._source_bag is None:
            self._source_bag = _bag(self.source, self.slot)
        return self._source_bag

    def undo(self) -> None:
        """Everything as it was before the bake."""
        adt = self.owner.animation_data
        if self.track is not None:
            adt.nla_tracks.remove(self.track)
            self.track = None
        if self.change is not None:
            bpy.data.actions.remove(self.change)
            self.change = None
        adt.action = None
        if self.work is not None:
            bpy.data.actions.remove(self.work)
            self.work = None
        for track, mute in self.muted:
            track.mute = mute
        if self.fresh:
            adt.action = self.source
            adt.action_slot = self.slot
        for track in reversed(self.made):
            if track.name == SOURCE_TRACK:
                adt.nla_tracks.remove(track)
            else:
                _remove_track(self.owner, track)  # with the base action it may hold
        self.made = []


def _span(
    context: bpy.types.Context, action: bpy.types.Action, frames: np.ndarray
) -> tuple[int, int]:
    scene = context.scene
    first = min(scene.frame_start, action.frame_range[0], frames[0])
    last = max(scene.frame_end, action.frame_range[1], frames[-1])
    return int(np.floor(first)), int(np.ceil(last))


def _strip(
    track: bpy.types.NlaTrack,
    name: str,
    action: bpy.types.Action,
    slot: bpy.types.ActionSlot,
    span: tuple[int, int],
    blend: str = "REPLACE",
):
    """A strip of ``action`` on ``track`` playing its frames one to one over ``span``."""
    strip = track.strips.new(name, span[0], action)
    strip.action_slot = slot
    strip.action_frame_start = span[0]
    strip.action_frame_end = span[1]
    strip.blend_type = blend
    strip.extrapolation = "HOLD"
    return strip


def _transform_paths(owner: bpy.types.Object, refs: Sequence[ControlRef]) -> list[tuple[str, int]]:
    paths = []
    for ref in refs:
        for name in TRANSFORM_CHANNELS:
            paths.extend((ref.data_path_prefix + name, i) for i in range(_width(name)))
    return paths


def _base_values(owner: bpy.types.Object, refs: Sequence[ControlRef]) -> dict:
    """(data_path, index) -> the value the source pose has, of every transform
    channel of ``refs``: from the base track where it holds one, else the
    property as it is (nothing animates it)."""
    base = _named(owner, BASE_TRACK)
    base_bag = None
    if base is not None and len(base.strips):
        base_bag = _bag(base.strips[0].action, base.strips[0].action_slot)
    values = {}
    for path, index in _transform_paths(owner, refs):
        fcurve = _curve(base_bag, path, index)
        if fcurve is not None:
            values[(path, index)] = float(fcurve.keyframe_points[0].co[1])
            continue
        try:
            values[(path, index)] = float(owner.path_resolve(path)[index])
        except (ValueError, IndexError, TypeError):
            continue
    return values


def prepare(
    context: bpy.types.Context,
    owner: bpy.types.Object,
    lattice: bpy.types.Object,
    refs: Sequence[ControlRef],
    frames: np.ndarray,
) -> _Layer:
    """Mute this lattice's earlier layer and those above it, and play a working
    copy of the source on top for the bake to write into (on the first layer,
    ``finish`` puts the source on its track)."""
    adt = owner.animation_data
    track = source_track(owner)
    base_values = _base_values(owner, refs)
    if track is None:
        source, slot = adt.action, adt.action_slot
        span = _span(context, source, frames)
        layer = _Layer(owner, lattice, source, slot, span, base_values, fresh=True)
    else:
        strip = track.strips[0]
        source, slot = strip.action, strip.action_slot
        span = (int(strip.frame_start), int(strip.frame_end))
        layer = _Layer(owner, lattice, source, slot, span, base_values)
    layer.old = find_layer(owner, lattice)
    # Every layer muted: each change is its own warp's of the source, whatever
    # the others' influence (they add theirs; one alone plays its Action bake).
    for other in layer_tracks(owner):
        layer.muted.append((other, other.mute))
        other.mute = True
    work = source.copy()
    work.use_fake_user = False
    work.name = f"{source.name}.spacewarp_work"
    layer.work = work
    adt.action = work
    adt.action_slot = work.slots.get(slot.identifier)
    return layer


def _layer_bag(track: bpy.types.NlaTrack):
    strip = track.strips[0]
    return _bag(strip.action, strip.action_slot)


def _lower(
    layer: _Layer,
    data_path: str,
    family: str,
    samples: np.ndarray,
    below: Sequence[bpy.types.NlaTrack] | None = None,
) -> np.ndarray:
    """(S, width) what the stack below the new layer plays on a channel: the
    source (or its base) and the layer tracks ``below`` (default: every
    unmuted one; a bake mutes its own and those above)."""
    width = _width(family)
    source_bag = layer.source_bag()
    values = np.empty((len(samples), width))
    for i in range(width):
        fcurve = _curve(source_bag, data_path, i)
        if fcurve is not None:
            values[:, i] = _play(fcurve, samples)
        else:
            values[:, i] = layer.base_values.get((data_path, i), 1.0 if family == "scale" else 0.0)
    if below is None:
        below = [t for t in layer_tracks(layer.owner) if not t.mute]
    for track in below:
        bag = _layer_bag(track)
        curves = [_curve(bag, data_path, i) for i in range(width)]
        if not any(curves):
            continue
        identity = np.array([1.0, 0.0, 0.0, 0.0])
        neutral = identity if family == "rotation_quaternion" else np.zeros(width)
        if family == "scale":
            neutral = np.ones(width)
        upper = np.tile(neutral, (len(samples), 1))
        for i, fcurve in enumerate(curves):
            if fcurve is not None:
                upper[:, i] = evaluate(fcurve, samples)
        influence = _strip_influence(track.strips[0], samples)
        if family == "rotation_quaternion":
            values = combine(family, values, upper, influence)
        else:
            values = np.column_stack(
                [combine(family, values[:, i], upper[:, i], influence) for i in range(width)]
            )
    return values


def _play(fcurve: bpy.types.FCurve, frames: np.ndarray) -> np.ndarray:
    """(S,) what ``fcurve`` plays at ``frames`` (S,): from its keys in NumPy
    where it is a piecewise cubic (under a Cycles modifier: within its keys),
    else as Blender evaluates it, frame by frame."""
    frames = np.asarray(frames, float)
    piece = _piecewise(fcurve, cycles=True)
    if piece is not None and len(piece.controls):
        if len(frames) == len(piece.knots) and np.array_equal(frames, piece.knots):
            return _at_knots(piece)
        if not is_cyclic(fcurve) or (
            frames.min() >= piece.knots[0] and frames.max() <= piece.knots[-1]
        ):
            return piece.at(frames)
    return evaluate(fcurve, frames)


def _at_knots(piece: Piecewise) -> np.ndarray:
    """(K,) ``piece.at(piece.knots)`` without evaluating: at its own knots a
    piecewise cubic plays its keys' values (mocap keyed on every frame is read
    at those frames). Zeros are evaluated still: their sign is the sum's."""
    values = np.append(piece.controls[:, 0], piece.controls[-1, 3])
    zero = values == 0.0
    if zero.any():
        values[zero] = piece.at(piece.knots[zero])
    return values


def _warped(
    layer: _Layer, data_path: str, width: int, samples: np.ndarray, lower: np.ndarray
) -> np.ndarray:
    """(S, width) what the working copy plays on a channel (the stack below
    where it has no curve)."""
    bag = layer.work_bag()
    values = lower.copy()
    for i in range(width):
        fcurve = _curve(bag, data_path, i)
        if fcurve is not None:
            values[:, i] = evaluate(fcurve, samples)
    return values


def _tight(settings: BakeSettings, diagonal: float) -> BakeSettings:
    """The bake's settings with the tolerances a change is fitted within."""
    return dataclasses.replace(
        settings,
        location_tolerance=min(settings.location_tolerance, LOCATION_SHARE * diagonal),
        rotation_tolerance=min(settings.rotation_tolerance, ROTATION_DEGREES),
    )


def _fit_change(
    fcurve: bpy.types.FCurve,
    seed: bpy.types.FCurve | None,
    frames: np.ndarray,
    samples: np.ndarray,
    values: np.ndarray,
    settings: BakeSettings,
    name: str,
    index: int,
):
    """Fit one component of the change, (S,) ``values`` at every frame and half
    frame, into ``fcurve`` in the bake's mode; ``seed`` is the working copy's
    curve (its keys are the ones Keep Keys keeps), or None."""
    tolerance = settings.tolerance(name, index)
    at_frames = values[::2]
    between = (samples[1::2], values[1::2])
    if settings.mode == "ALL_FRAMES":
        simplify = tolerance if settings.simplify else None
        return write_every_frame(fcurve, frames, at_frames, name, index, simplify, between)
    if seed is None:
        return new_channel(fcurve, frames, at_frames, tolerance, name, index, between)
    keys = read_keys(seed)
    key_frames = keys["co"][0::2]
    inside = (key_frames >= frames[0] - 1e-4) & (key_frames <= frames[-1] + 1e-4)
    write_keys(fcurve, {k: v.reshape(len(inside), -1)[inside].ravel() for k, v in keys.items()})
    if is_cyclic(seed) and inside.all():
        copy_cycles(seed, fcurve)  # the change repeats as the warped curve does
    return keep_keys(fcurve, frames, at_frames, tolerance, "REFINE", name, index, between)


def _written(layer: _Layer, report: BakeReport, refs: Sequence[ControlRef]) -> dict:
    """{data_path: (channel, group, [index])} of every channel component the
    bake wrote for this object."""
    by_label = {ref.label: ref for ref in refs}
    paths = {}
    for control in report.controls:
        ref = by_label.get(control.label)
        if ref is None or ref.object() != layer.owner:
            continue
        for fit in control.channels:
            entry = paths.setdefault(
                ref.data_path_prefix + fit.path, (fit.path, ref.group_name, set())
            )
            entry[2].add(fit.index)
    return {path: (f, g, sorted(i)) for path, (f, g, i) in paths.items()}


def _new_action(name: str, owner: bpy.types.Object, marker_key: str, marker: str):
    action = bpy.data.actions.new(name)
    slot = action.slots.new(owner.id_type, owner.name)
    action[marker_key] = marker
    return action, slot, compat.ensure_channelbag(action, slot)


#: Channels COMBINE adds (``NEC_MIX_ADD``, and axis-angle as its components).
ADDITIVE = ("location", "rotation_euler", "rotation_axis_angle")


@functools.cache
def _enum(attribute: str, identifier: str) -> int:
    return enum_value(attribute, identifier)


def _write_bezier(
    fcurve: bpy.types.FCurve,
    knots: np.ndarray,
    values: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
) -> None:
    """Replace every key of ``fcurve`` by Bezier keys at ``knots`` (M,) with
    ``values`` (M,) and free (M, 2) handles, in one bulk write."""
    m = len(knots)
    keys = {
        "co": np.column_stack([knots, values]).astype(np.float32).ravel(),
        "handle_left": np.asarray(left, np.float32).ravel(),
        "handle_right": np.asarray(right, np.float32).ravel(),
        "interpolation": np.full(m, _enum("interpolation", "BEZIER"), np.int32),
        "handle_left_type": np.full(m, _enum("handle_left_type", "FREE"), np.int32),
        "handle_right_type": np.full(m, _enum("handle_right_type", "FREE"), np.int32),
    }
    write_keys(fcurve, keys)


def _piecewise(fcurve: bpy.types.FCurve, cycles: bool = False) -> Piecewise | None:
    """The curve as the piecewise cubic it plays, or None where it is not one
    (other interpolations, modifiers, linear extrapolation). With ``cycles``, a
    Cycles modifier is allowed (the caller repeats the result the same way)."""
    if fcurve.extrapolation != "CONSTANT":
        return None
    modifiers = [m for m in fcurve.modifiers if not m.mute] if len(fcurve.modifiers) else []
    if modifiers and not (cycles and len(modifiers) == 1 and modifiers[0].type == "CYCLES"):
        return None
    points = fcurve.keyframe_points
    n = len(points)
    interpolation = np.empty(n, np.int32)
    points.foreach_get("interpolation", interpolation)
    linear = interpolation == _enum("interpolation", "LINEAR")
    bezier = interpolation == _enum("interpolation", "BEZIER")
    if not (linear | bezier)[:-1].all():
        return None
    arrays = {}
    for name in ("co", "handle_left", "handle_right"):
        arrays[name] = np.empty(2 * n, np.float32)
        points.foreach_get(name, arrays[name])
    return Piecewise.from_keys(arrays["co"], arrays["handle_left"], arrays["handle_right"], linear)


_CYCLES_SETTINGS = ("mode_before", "mode_after", "cycles_before", "cycles_after")


def _same_cycles(a: bpy.types.FCurve, b: bpy.types.FCurve) -> bool:
    """Whether curves ``a`` and ``b`` repeat alike: one Cycles modifier each, the
    same settings, keys over the same frames."""
    if a is None or b is None or not len(a.modifiers) or not len(b.modifiers):
        return False
    ma, mb = ([m for m in c.modifiers if not m.mute] for c in (a, b))
    if len(ma) != 1 or len(mb) != 1 or ma[0].type != "CYCLES" or mb[0].type != "CYCLES":
        return False
    if any(getattr(ma[0], n) != getattr(mb[0], n) for n in _CYCLES_SETTINGS):
        return False
    ends = [(c.keyframe_points[0].co[0], c.keyframe_points[-1].co[0]) for c in (a, b)]
    return bool(np.allclose(ends[0], ends[1], atol=1e-4))


def _exact_change(
    layer: _Layer,
    out: bpy.types.FCurve,
    data_path: str,
    index: int,
    below: Sequence[bpy.types.NlaTrack] | None,
) -> bool:
    """Write ``warped - lower`` of an additive component into ``out`` exactly,
    as a piecewise cubic on the union of the keys of the curves involved (the
    warped curve's keys, for a Keep Keys bake), where each of them is one and
    the layers below have a fixed influence. Returns whether it could."""
    work = _curve(layer.work_bag(), data_path, index)
    source = _curve(layer.source_bag(), data_path, index)
    terms = [(work, 1.0), (source, -1.0)]
    for track in below:
        upper = _curve(_layer_bag(track), data_path, index)
        if upper is None:
            continue
        strip = track.strips[0]
        keyed = strip.fcurves.find("influence")
        if keyed is not None and len(keyed.keyframe_points):
            return False
        terms.append((upper, -(strip.influence if strip.use_animated_influence else 1.0)))
    cycles = len(terms) == 2 and _same_cycles(work, source)
    curves = []
    for fcurve, weight in terms:
        if fcurve is None:
            base = layer.base_values.get((data_path, index), 0.0)
            curves.append((Piecewise.constant(base), weight))
            continue
        piece = _piecewise(fcurve, cycles)
        if piece is None:
            return False
        curves.append((piece, weight))
    knots = union_knots([c for c, _ in curves])
    if len(knots) < 2:
        knots = np.array([knots[0], knots[0] + 1.0])
    controls = sum(weight * curve.on(knots) for curve, weight in curves)
    _write_bezier(out, knots, *as_keys(knots, controls))
    if cycles:
        copy_cycles(work, out)
    return True


def _constant_lower(
    layer: _Layer, data_path: str, index: int, below: Sequence[bpy.types.NlaTrack] | None
) -> float | None:
    """The value the stack below plays on a component where it holds still (no
    layer below animates it, the source keys it with one value or not at all),
    else None."""
    if any(_curve(_layer_bag(t), data_path, index) for t in below):
        return None
    source = _curve(layer.source_bag(), data_path, index)
    if source is None:
        return layer.base_values.get((data_path, index), 1.0 if "scale" in data_path else 0.0)
    piece = _piecewise(source)
    if piece is None or (len(piece.controls) and np.ptp(piece.controls) > 0):
        return None
    return float(piece.controls[0, 0]) if len(piece.controls) else piece.value


def _left_product(p: np.ndarray) -> np.ndarray:
    """(4, 4) the matrix of q -> p @ q (w, x, y, z quaternions)."""
    w, x, y, z = p
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def _exact_linear(
    layer: _Layer,
    bag: bpy.types.ActionChannelbag,
    data_path: str,
    family: str,
    group: str,
    indices: Sequence[int],
    below: Sequence[bpy.types.NlaTrack] | None,
) -> bool:
    """Write the change of components over a still lower exactly, where it is a
    linear map of the warped curves: ``normalize(lower)^-1 @ warped`` for a
    quaternion (COMBINE normalizes both), ``warped / lower`` for scale.
    Returns whether it could."""
    lower = [_constant_lower(layer, data_path, i, below) for i in range(_width(family))]
    if any(v is None for v in lower):
        return False
    work_bag = layer.work_bag()
    works = [_curve(work_bag, data_path, i) for i in indices]
    if any(w is None for w in works):
        return False
    cycles = all(_same_cycles(works[0], w) for w in works)
    pieces = [_piecewise(w, cycles) for w in works]
    if any(p is None for p in pieces):
        return False
    knots = union_knots(pieces)
    if len(knots) < 2:
        knots = np.array([knots[0], knots[0] + 1.0])
    warped = np.stack([p.on(knots) for p in pieces])  # (components, M - 1, 4)
    if family == "rotation_quaternion":
        q = np.array(lower) / (np.linalg.norm(lower) or 1.0)
        matrix = _left_product(q * np.array([1.0, -1.0, -1.0, -1.0]))
        controls = np.einsum("ij,jmk->imk", matrix, warped)
        if controls[0, 0, 0] < 0:  # w >= 0: a fraction of it turns the short way
            controls = -controls
    else:
        scale = np.array([1.0 / v if v else 1.0 for v in lower])[list(indices)]
        controls = warped * scale[:, None, None]
    for c, i in enumerate(indices):
        fcurve = compat.ensure_fcurve(bag, data_path, i, group)
        _write_bezier(fcurve, knots, *as_keys(knots, controls[c]))
        if cycles:
            copy_cycles(works[0], fcurve)
    return True


def _every_frame_keys(layer: _Layer, written: dict) -> dict | None:
    """{(data_path, index): (F-curve, (K, 2) keys)} of the working copy's curves
    of ``written``, every component of a quaternion (which COMBINE blends
    whole) keyed on the same frames; None where one is missing or they differ,
    or a modifier other than Cycles would play on top of the change too."""
    bag = layer.work_bag()
    found = {}
    for data_path, (family, _, indices) in written.items():
        if family == "rotation_quaternion":
            indices = range(4)
        frames = None
        for i in indices:
            fcurve = _curve(bag, data_path, i)
            if fcurve is None or any(m.type != "CYCLES" and not m.mute for m in fcurve.modifiers):
                return None
            co = np.empty(2 * len(fcurve.keyframe_points), np.float32)
            fcurve.keyframe_points.foreach_get("co", co)
            co = co.reshape(-1, 2)
            if family == "rotation_quaternion" and frames is not None:
                if not np.array_equal(frames, co[:, 0]):
                    return None
            frames = co[:, 0]
            found[(data_path, i)] = (fcurve, co)
    return found


def _change_in_place(layer: _Layer, written: dict) -> tuple | None:
    """(action, slot) the working copy turned into the layer's change, where an
    All Frames bake keyed it on every frame (automatic handles): each key's
    value becomes the change there, so the curves are written once. None (the
    copy untouched) where a quaternion's components are keyed apart."""
    keyed = _every_frame_keys(layer, written)
    if keyed is None:
        return None
    for data_path in written:
        family = _family(data_path)
        components = [(i, *keyed[(p, i)]) for p, i in keyed if p == data_path]
        x = components[0][2][:, 0].astype(float)
        lower = _lower(layer, data_path, family, x)
        if family == "rotation_quaternion":
            warped = np.column_stack([co[:, 1] for _, _, co in components]).astype(float)
            delta = change(family, lower, warped)
            values = {i: delta[:, i] for i, _, _ in components}
        else:
            values = {}
            for i, _, co in components:
                own = (
                    lower
                    if np.array_equal(co[:, 0], x)
                    else _lower(layer, data_path, family, co[:, 0].astype(float))
                )
                values[i] = change(family, own[:, i], co[:, 1].astype(float))
        for i, fcurve, co in components:
            co[:, 1] = values[i]
            points = fcurve.keyframe_points
            points.foreach_set("co", co.ravel())
            _auto_clamped(points, len(co))
            fcurve.update()  # automatic handles recomputed through the new values
    return _as_change_action(layer, set(keyed))


def _auto_clamped(points: bpy.types.bpy_prop_collection, count: int) -> None:
    """Every one of ``count`` keyframe ``points`` Auto Clamped on both sides,
    written only where one is not (an All Frames bake keys them so already)."""
    auto = _enum("handle_left_type", "AUTO_CLAMPED")
    types = np.empty(count, np.int32)
    for side in ("handle_left_type", "handle_right_type"):
        points.foreach_get(side, types)
        if (types != auto).any():
            points.foreach_set(side, np.full(count, auto, np.int32))


def _as_change_action(layer: _Layer, kept: set) -> tuple:
    """(action, slot) the working copy, its curves but ``kept`` ((data_path,
    index)) and its other slots gone, named and marked as the layer's."""
    work, slot = layer.work, layer.work.slots.get(layer.slot.identifier)
    bag = layer.work_bag()
    for fcurve in [fc for fc in bag.fcurves if (fc.data_path, fc.array_index) not in kept]:
        bag.fcurves.remove(fcurve)
    for group in [g for g in bag.groups if not len(g.channels)]:
        bag.groups.remove(group)
    for other in [s for s in work.slots if s != slot]:
        work.slots.remove(other)
    for key in list(work.keys()):
        del work[key]
    work.name = f"{layer.owner.name}.{layer.lattice.name}.spacewarp_layer"
    work[LAYER_KEY] = layer.lattice
    layer.work = None
    return work, slot


def _change_action(
    layer: _Layer, written: dict, frames: np.ndarray, settings: BakeSettings
) -> tuple:
    """(action, slot, [ChannelFit]) the layer's change, fitted in the bake's mode."""
    if settings.mode == "ALL_FRAMES" and not settings.simplify:
        made = _change_in_place(layer, written)
        if made is not None:
            return (*made, [])
    samples = np.linspace(frames[0], frames[-1], 2 * len(frames) - 1)
    action, slot, bag = _new_action(
        f"{layer.owner.name}.{layer.lattice.name}.spacewarp_layer",
        layer.owner,
        LAYER_KEY,
        layer.lattice,
    )
    work_bag = layer.work_bag()
    below = [t for t in layer_tracks(layer.owner) if not t.mute]
    fits = []
    for data_path, (family, group, indices) in written.items():
        if family == "rotation_quaternion":
            indices = range(4)  # COMBINE blends the whole quaternion
        if family in ("rotation_quaternion", "scale") and _exact_linear(
            layer, bag, data_path, family, group, indices, below
        ):
            continue
        if family in ADDITIVE:
            exact = []
            for i in indices:
                fcurve = compat.ensure_fcurve(bag, data_path, i, group)
                if not _exact_change(layer, fcurve, data_path, i, below):
                    exact.append(i)
            indices = exact  # the components left to fit
        if not indices:
            continue
        width = _width(family)
        lower = _lower(layer, data_path, family, samples)
        warped = _warped(layer, data_path, width, samples, lower)
        if family == "rotation_quaternion":
            delta = change(family, lower, warped)
        else:
            delta = np.column_stack(
                [change(family, lower[:, i], warped[:, i]) for i in range(width)]
            )
        for i in indices:
            fcurve = compat.ensure_fcurve(bag, data_path, i, group)
            seed = _curve(work_bag, data_path, i)
            fits.append(
                _fit_change(fcurve, seed, frames, samples, delta[:, i], settings, family, i)
            )
    return action, slot, fits


def _base_channels(layer: _Layer, bag: bpy.types.ActionChannelbag) -> list[tuple[str, int]]:
    """The channels the layer animates that nothing below it keys."""
    source_bag = layer.source_bag()
    below = [t for t in layer_tracks(layer.owner) if not t.mute]
    out = []
    for fcurve in bag.fcurves:
        key = (fcurve.data_path, fcurve.array_index)
        if _curve(source_bag, *key) is None and not any(_curve(_layer_bag(t), *key) for t in below):
            out.append(key)
    return out


def _source_tracks(layer: _Layer, channels: Sequence[tuple[str, int]]) -> None:
    """On the first layer: the base track (where ``channels`` need one) and the
    source's track above it, at the bottom of the stack."""
    adt = layer.owner.animation_data
    base = None
    if channels:
        base = adt.nla_tracks.new()
        base.name = BASE_TRACK
        layer.made.append(base)
    track = adt.nla_tracks.new(prev=base)
    track.name = SOURCE_TRACK
    layer.made.append(track)
    _strip(track, layer.source.name, layer.source, layer.slot, layer.span)


def _ensure_base(layer: _Layer, channels: Sequence[tuple[str, int]]) -> None:
    """Constant keys of the source pose for ``channels`` in the base track, made
    when missing: right over the source (Blender adds tracks over others only;
    the source keys none of these channels)."""
    if not channels:
        return
    track = _named(layer.owner, BASE_TRACK)
    if track is None:
        track = layer.owner.animation_data.nla_tracks.new(prev=source_track(layer.owner))
        track.name = BASE_TRACK
        layer.made.append(track)
    if not len(track.strips):
        action, slot, _ = _new_action(
            f"{layer.owner.name}.spacewarp_base", layer.owner, BASE_KEY, layer.owner
        )
        _strip(track, action.name, action, slot, layer.span)
    strip = track.strips[0]
    bag = compat.ensure_channelbag(strip.action, strip.action_slot)
    for path, index in channels:
        if _curve(bag, path, index) is not None:
            continue
        fcurve = compat.ensure_fcurve(bag, path, index, "")
        value = layer.base_values.get((path, index))
        if value is None:
            value = float(layer.owner.path_resolve(path)[index])
        fcurve.keyframe_points.insert(layer.span[0], value).interpolation = "CONSTANT"


def finish(
    layer: _Layer,
    report: BakeReport,
    refs: Sequence[ControlRef],
    frames: np.ndarray,
    settings: BakeSettings,
) -> object:
    """Turn the bake's working copy into the layer's track; returns the track."""
    adt = layer.owner.animation_data
    written = _written(layer, report, refs)
    action, slot, fits = _change_action(layer, written, frames, settings)
    layer.change = action
    channels = _base_channels(layer, _bag(action, slot))
    if layer.fresh:
        _source_tracks(layer, channels)
    _ensure_base(layer, channels)
    adt.action = None
    if layer.work is not None:  # not turned into the change
        bpy.data.actions.remove(layer.work)
        layer.work = None
    for track, mute in layer.muted:
        track.mute = mute
    old = layer.old
    tracks = list(adt.nla_tracks)
    prev = tracks[tracks.index(old) - 1] if old is not None else None
    track = adt.nla_tracks.new(prev=prev)
    track.name = LAYER_TRACK
    strip = _strip(
        track, layer.lattice.name, action, slot, _baked_span(action, frames, layer.span), "COMBINE"
    )
    if strip.frame_end < layer.span[1] or strip.frame_start > layer.span[0]:
        strip.extrapolation = "NOTHING"  # the source alone outside, as an Action bake
    strip.use_animated_influence = True
    influence = strip.fcurves.find("influence")
    influence.keyframe_points.clear()  # a slider until the animator keys it
    strip.influence = 1.0
    layer.track = track
    return track, fits


def _baked_span(
    action: bpy.types.Action, frames: np.ndarray, span: tuple[int, int]
) -> tuple[int, int]:
    """The frames a change plays over: the baked frames, or, where its curves
    cycle (as the warped ones do), the source strip's ``span``."""
    bag = _bag(action, action.slots[0])
    if any(len(fc.modifiers) for fc in bag.fcurves):
        return span
    return int(np.floor(frames[0])), int(np.ceil(frames[-1]))


def settle(layer: _Layer) -> None:
    """Once every object's layer is finished: the earlier layer of the lattice
    gives the new one its influence and mute and goes; the tracks are named."""
    if layer.old is not None:
        _carry_over(layer.old, layer.track)
        names = _names(layer.old)
        _remove_track(layer.owner, layer.old)
        _rename(layer.track, *names)
    layer.made, layer.track, layer.change = [], None, None
    name_tracks(layer.owner)


def _carry_over(old: tuple, track: bpy.types.NlaTrack) -> None:
    """The animator's influence (value and keys) and mute of a layer replaced."""
    before, after = old.strips[0], track.strips[0]
    after.influence = before.influence
    keys = before.fcurves.find("influence")
    if keys is not None and len(keys.keyframe_points):
        write_keys(after.fcurves.find("influence"), read_keys(keys))
    track.mute = old.mute


def _names(track: bpy.types.NlaTrack) -> tuple:
    """(track, strip, action, name given) names of a layer, to keep on a re-bake."""
    strip = track.strips[0]
    return track.name, strip.name, strip.action.name, strip.action.get(NAMED_KEY)


def _rename(
    track: bpy.types.NlaTrack, track_name: str, strip_name: str, action_name: str, given: str | None
) -> None:
    """A re-baked layer under the names of the one it replaces (gone by now)."""
    strip = track.strips[0]
    track.name, strip.name, strip.action.name = track_name, strip_name, action_name
    if given is not None:
        strip.action[NAMED_KEY] = given


def layer_fcurves(lattice: bpy.types.Object) -> list:
    """Every F-curve of the layers of ``lattice`` (the channels its layer bake
    wrote, as changes), for Simplify's Baked Channels."""
    curves = []
    for _, track in lattice_layers(lattice):
        bag = _layer_bag(track)
        curves.extend(bag.fcurves if bag is not None else ())
    return curves


def _remove_track(owner: bpy.types.Object, track: bpy.types.NlaTrack) -> None:
    action = _action_of(track)
    owner.animation_data.nla_tracks.remove(track)
    if action is not None and action.users == 0:
        bpy.data.actions.remove(action)


def name_tracks(owner: bpy.types.Object) -> None:
    """``Spacewarp`` for a single layer, ``Spacewarp <lattice>`` for several;
    a track the animator renamed keeps its name."""
    tracks = layer_tracks(owner)
    for track in tracks:
        action = _action_of(track)
        given = action.get(NAMED_KEY)
        if given is not None and track.name != given:
            continue  # the animator renamed it: theirs
        lattice = layer_lattice(track)
        track.name = LAYER_TRACK if len(tracks) == 1 else f"{LAYER_TRACK} {lattice.name}"
        action[NAMED_KEY] = track.name


# -- The bake, revert and apply ---------------------------------------------------------


def bake_layer(
    context: bpy.types.Context,
    lattice: bpy.types.Object,
    warp: WarpSolution,
    settings: BakeSettings,
    between_of: Callable[..., object],
) -> Generator[tuple[int, int], None, BakeReport]:
    """Bake the warp of ``lattice`` onto a layer track of each warped object (see
    the module): a generator like ``bake_steps``, returning the report, whose
    ``layers`` name each object's track. ``between_of()`` gives the warp between
    frames, evaluated once the source plays (as ``session._between``).

    If a step fails or the generator is closed before the end, every object is
    left as it was (its earlier layer too)."""
    refs = warp.samples.controls
    frames = warp.samples.frames
    owners = list(dict.fromkeys(ref.object() for ref in refs))
    layers, finished = [], False
    try:
        for owner in owners:
            own = [ref for ref in refs if ref.object() == owner]
            layers.append(prepare(context, owner, lattice, own, frames))
        report = yield from bake_steps(context, warp, settings, between_of())
        tight = _tight(settings, warp.diagonal)
        notes = (slide_note(lattice), _stack_note(layers))
        report.layer_note = "; ".join(n for n in notes if n)
        for layer in layers:
            finish(layer, report, refs, frames, tight)
        for layer in layers:
            settle(layer)
        finished = True
        report.layers = {o.name: [t.name for t in layer_tracks(o)] for o in owners}
    finally:
        if not finished:
            for layer in reversed(layers):
                layer.undo()
    return report


def _stack_note(layers: Sequence) -> str | None:
    """What the curve error measures where an object plays other layers too."""
    if not any(t is not one.old for one in layers for t in layer_tracks(one.owner)):
        return None
    return (
        "the curve error is of this layer alone over the source; "
        "the other layers add their own changes"
    )


def slide_note(lattice: bpy.types.Object) -> str | None:
    """What the animator should know of a layer's influence with FK legs kept
    planted, or None: IK feet blend their planted positions (a foot still at
    both ends stays still), FK legs blend joint rotations under a blended root."""
    settings = getattr(lattice, "spacewarp", None)  # None: the add-on is not registered
    if settings is None or not settings.plants or not plant_setup_of(lattice).legs:
        return None
    return "FK feet stay planted at influence 1 only: in between they may slide"


def _base_of(owner: bpy.types.Object) -> dict:
    """(data_path, index) -> value of every channel the base track holds."""
    base = _named(owner, BASE_TRACK)
    if base is None or not len(base.strips):
        return {}
    bag = _layer_bag(base)
    return {
        (fc.data_path, fc.array_index): float(fc.keyframe_points[0].co[1])
        for fc in (bag.fcurves if bag is not None else ())
        if len(fc.keyframe_points)
    }


def _unlayer(owner: bpy.types.Object) -> None:
    """The source back as the active action, its base and source tracks gone,
    and the channels only the base held given back their source pose."""
    adt = owner.animation_data
    values = _base_of(owner)
    source = source_track(owner)
    strip = source.strips[0]
    action, slot = strip.action, strip.action_slot
    base = _named(owner, BASE_TRACK)
    if base is not None:
        _remove_track(owner, base)
    adt.nla_tracks.remove(source)
    adt.action = action
    adt.action_slot = slot
    for (path, index), value in values.items():
        try:
            owner.path_resolve(path)[index] = value
        except (ValueError, IndexError, TypeError):
            continue


def revert_layers(lattice: bpy.types.Object) -> int:
    """Remove every layer of ``lattice`` and its action; an object left with
    none plays its source as its active action again, exactly as before the
    first layer. Returns the number of layers removed."""
    found = lattice_layers(lattice)
    for owner, track in found:
        _remove_track(owner, track)
        if not layer_tracks(owner):
            _unlayer(owner)
        else:
            name_tracks(owner)
    if found:
        bpy.context.scene.frame_set(bpy.context.scene.frame_current)
    return len(found)


def apply_problem(lattice: bpy.types.Object) -> str | None:
    """Why ``lattice``'s layer cannot be applied, or None."""
    if not lattice_layers(lattice):
        return f"'{lattice.name}' has no layer to apply"
    return None


def _conjugated(
    owner: bpy.types.Object,
    track: bpy.types.NlaTrack,
    data_path: str,
    frames: np.ndarray,
    source: np.ndarray,
    merged: dict,
) -> np.ndarray:
    """(S, 4) the source quaternion that, under the unmuted layers below
    ``track`` (their product B), plays what the stack through ``track`` played:
    ``normalize(source) @ B @ C @ B^-1``, where ``merged`` (S, 4) is
    ``normalize(source) @ C``, C the layer at its influence. Quaternions do not
    commute: the layers above and below stay as they are, so those below are
    taken out again on the right."""
    tracks = layer_tracks(owner)
    below = [t for t in tracks[: tracks.index(track)] if not t.mute]
    if not any(_curve(_layer_bag(t), data_path, i) for t in below for i in range(4)):
        return merged
    layer = _Layer(owner, None, source.action, source.action_slot, (0, 0), _base_of(owner))
    lower = _normalized(_lower(layer, data_path, "rotation_quaternion", frames, below=[]))
    stacked = _lower(layer, data_path, "rotation_quaternion", frames, below=below)
    product = _qmul(lower * np.array([1.0, -1.0, -1.0, -1.0]), stacked)  # B
    inverse = product * np.array([1.0, -1.0, -1.0, -1.0])
    layer_part = _qmul(lower * np.array([1.0, -1.0, -1.0, -1.0]), merged)  # C
    return _qmul(_qmul(stacked, layer_part), inverse)


@contextlib.contextmanager
def sources_active(objects: Sequence[bpy.types.Object] | None) -> Iterator[None]:
    """Each of ``objects`` that plays its source under layers has it as its
    active action (as ``sources`` expects) while the block runs."""
    set_now = []
    for owner in objects:
        track = source_track(owner) if owner is not None else None
        adt = owner.animation_data if owner is not None else None
        if track is None or adt.action is not None:
            continue
        adt.action = track.strips[0].action
        adt.action_slot = track.strips[0].action_slot
        set_now.append(adt)
    try:
        yield
    finally:
        for adt in set_now:
            adt.action = None


def _played(owner: bpy.types.Object, track: bpy.types.NlaTrack, frames: np.ndarray) -> dict:
    """{data_path: (S, width) values} of the channels ``track``'s layer
    animates, as source and layer play them together (the layer at its
    influence), at ``frames`` (S,)."""
    strip = track.strips[0]
    bag = _layer_bag(track)
    source = source_track(owner).strips[0]
    layer = _Layer(owner, None, source.action, source.action_slot, (0, 0), _base_of(owner))
    influence = np.zeros(len(frames)) if track.mute else _strip_influence(strip, frames)
    out = {}
    for data_path in dict.fromkeys(fc.data_path for fc in bag.fcurves):
        family = _family(data_path)
        width = _width(family)
        lower = _lower(layer, data_path, family, frames, below=[])
        neutral = {"rotation_quaternion": [1.0, 0, 0, 0], "scale": [1.0] * 3}
        upper = np.tile(neutral.get(family, [0.0] * width), (len(frames), 1)).astype(float)
        for i in range(width):
            fcurve = _curve(bag, data_path, i)
            if fcurve is not None:
                upper[:, i] = evaluate(fcurve, frames)
        if family == "rotation_quaternion":
            merged = combine(family, lower, upper, influence)
            out[data_path] = _conjugated(owner, track, data_path, frames, source, merged)
        else:
            out[data_path] = np.column_stack(
                [combine(family, lower[:, i], upper[:, i], influence) for i in range(width)]
            )
    return out


def apply_layer(lattice: bpy.types.Object, settings: BakeSettings | None = None) -> int:
    """Merge ``lattice``'s layer into each object's source action with Keep Keys
    (the animator's keys stay at their frames) and remove the layer; the source
    copy it keeps first lets Revert give the source back. InputError (nothing
    changed) when it cannot. Returns the number of objects merged."""
    settings = settings or BakeSettings()
    trouble = apply_problem(lattice)
    if trouble:
        raise InputError(trouble)
    found = lattice_layers(lattice)
    first, last = lattice.spacewarp.frame_start, lattice.spacewarp.frame_end
    frames = np.arange(first, last + 1, dtype=float)
    samples = np.linspace(first, last, 2 * len(frames) - 1)
    merged = [(owner, track, _played(owner, track, samples)) for owner, track in found]
    for owner, track, played in merged:
        groups = {
            fc.data_path: fc.group.name if fc.group else "" for fc in _layer_bag(track).fcurves
        }
        _remove_track(owner, track)
        if not layer_tracks(owner):
            _unlayer(owner)
            _merge(lattice, owner, played, groups, frames, samples, settings)
            continue
        name_tracks(owner)  # the others stay, over the source they now play on
        with sources_active([owner]):
            _merge(lattice, owner, played, groups, frames, samples, settings)
    bpy.context.scene.frame_set(bpy.context.scene.frame_current)
    return len(merged)


def _merge(
    lattice: bpy.types.Object,
    owner: bpy.types.Object,
    played: dict,
    groups: dict,
    frames: np.ndarray,
    samples: np.ndarray,
    settings: BakeSettings,
) -> None:
    """Fit ``played`` ({data_path: (S, width)} at ``samples``) into ``owner``'s
    active action with Keep Keys, its source kept first for Revert."""
    ensure_sources(lattice.spacewarp, [owner])
    bag = compat.ensure_channelbag(owner.animation_data.action, owner.animation_data.action_slot)
    for data_path, values in played.items():
        family = _family(data_path)
        for i in range(values.shape[1]):
            fcurve = _curve(bag, data_path, i)
            tolerance = settings.tolerance(family, i)
            between = (samples[1::2], values[1::2, i])
            if fcurve is None:
                fcurve = compat.ensure_fcurve(bag, data_path, i, groups[data_path])
                new_channel(fcurve, frames, values[::2, i], tolerance, family, i, between)
                continue
            keep_keys(
                fcurve, frames, values[::2, i], tolerance, settings.fallback, family, i, between
            )
