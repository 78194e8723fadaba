"""Warp presets: a versioned JSON document that describes a warp independently of
any clip's size or length, so one warp applies to every clip and character.

Offsets are in the lattice's normalised coordinates: fractions of the box along
each of its axes, per control point, shape (l, m, n, 3). Keys, when present,
are at normalised times (0 = first frame of the range, 1 = last). Presets are
parsed as data only, and validated before anything runs.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .basis import INTERPOLATIONS
from .errors import InputError, parse_json
from .lattice import Lattice
from .messages import shown

FORMAT = "spacewarp-preset"
VERSION = 1
ORIENTATIONS = ("WORLD", "ARMATURE")

#: Limits of what a preset may ask for: Blender's lattices have at most 64
#: points per axis and 32,000 in all (``BKE_lattice_resize`` silently lowers
#: the longest axis past that); padding in fractions of the motion's size;
#: keys over time.
MAX_RESOLUTION = 64
MAX_POINTS = 32000
MAX_PADDING = 10.0
MAX_KEYS = 1000
MAX_PINS = 1000
#: A pin's control is an index below this (a clip has far fewer controls).
MAX_CONTROLS = 100_000
#: Pin targets may lie this many box sizes beyond the box on either side.
MAX_PIN_REACH = 10.0
#: Offsets (box fractions) beyond this many box sizes are refused: far past any
#: warp, and a huge one (1e300) overflows to infinity once scaled to the box.
MAX_OFFSET = 1000.0


@dataclass(frozen=True)
class PresetPin:
    """A pin independent of any clip: the ``control``-th control of the lattice
    (0: the first, a skeleton's root) at normalised ``time`` goes to ``target``
    (3,) in fractions of the lattice's rest box (0 to 1 inside it)."""

    control: int
    time: float
    target: tuple[float, float, float]
    weight: float = 1.0

    def to_dict(self) -> dict:
        return {
            "control": self.control,
            "time": self.time,
            "target": list(self.target),
            "weight": self.weight,
        }


@dataclass(frozen=True)
class Preset:
    resolution: tuple[int, int, int]
    interpolation: str
    padding: float
    orientation: str
    times: np.ndarray  # (K,) normalised times, increasing, in [0, 1]
    offsets: np.ndarray  # (K, l, m, n, 3) box fractions
    pins: tuple[PresetPin, ...] = ()

    @property
    def animated(self) -> bool:
        return len(self.times) > 1

    def offsets_at(self, time: float) -> np.ndarray:
        """(l, m, n, 3) offsets at normalised ``time``, linear between keys."""
        if not self.animated:
            return self.offsets[0]
        t = float(np.clip(time, self.times[0], self.times[-1]))
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        span = self.times[k + 1] - self.times[k]
        w = 0.0 if span == 0 else (t - self.times[k]) / span
        return (1 - w) * self.offsets[k] + w * self.offsets[k + 1]

    def applied(self, lattice: Lattice, time: float = 0.0) -> Lattice:
        """``lattice`` (undeformed, of the preset's resolution) with the preset's
        offsets at ``time`` turned into world displacements."""
        if lattice.resolution != self.resolution:
            raise InputError(
                f"preset field 'resolution': the preset is {self.resolution}, "
                f"the lattice {lattice.resolution}"
            )
        local = self.offsets_at(time) * lattice.box_extent_local
        return lattice.with_displacements(local @ lattice.matrix_world[:3, :3].T)

    def key_points(self, lattice: Lattice) -> np.ndarray:
        """(K, l, m, n, 3) world control points of ``lattice`` (undeformed, of
        the preset's resolution) at each of the preset's keys: ``applied`` at
        every key time, at once."""
        if lattice.resolution != self.resolution:
            raise InputError(
                f"preset field 'resolution': the preset is {self.resolution}, "
                f"the lattice {lattice.resolution}"
            )
        local = self.offsets * lattice.box_extent_local
        return lattice.points + local @ lattice.matrix_world[:3, :3].T

    # -- JSON ---------------------------------------------------------------------------

    def to_dict(self) -> dict:
        data = {
            "format": FORMAT,
            "version": VERSION,
            "resolution": list(self.resolution),
            "interpolation": self.interpolation,
            "padding": self.padding,
            "orientation": self.orientation,
        }
        if self.animated:
            data["keys"] = [
                {"time": float(t), "offsets": o.tolist()}
                for t, o in zip(self.times, self.offsets, strict=True)
            ]
        else:
            data["offsets"] = self.offsets[0].tolist()
        if self.pins:
            data["pins"] = [pin.to_dict() for pin in self.pins]
        return data

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_json(cls, text: str | bytes) -> Preset:
        """A preset from JSON text (or UTF-8 bytes); InputError for anything
        that is not a valid preset, never another exception."""
        return cls.from_dict(parse_json(text, "the preset"))

    @classmethod
    def from_dict(cls, data: object) -> Preset:
        """A preset from parsed JSON, every field checked (in time linear in its size)."""
        if not isinstance(data, dict):
            raise InputError("the preset must be a JSON object")
        if data.get("format") != FORMAT:
            raise InputError(
                f"preset field 'format': expected '{FORMAT}', got {shown(data.get('format'))}"
            )
        version = _field(data, "version", int)
        if version != VERSION:
            raise InputError(f"preset field 'version': expected {VERSION}, got {shown(version)}")
        resolution = _resolution(_field(data, "resolution", list))
        interpolation = _choice(data, "interpolation", INTERPOLATIONS)
        padding = _field(data, "padding", (int, float))
        if not (_finite(padding) and 0 <= padding <= MAX_PADDING):
            raise InputError(
                f"preset field 'padding': expected a number from 0 to {MAX_PADDING:g} "
                f"(fractions of the motion's size), got {shown(padding)}"
            )
        orientation = _choice(data, "orientation", ORIENTATIONS)
        times, offsets = _keys(data, (*resolution, 3))
        pins = _pins(data.get("pins", []))
        return cls(
            resolution, interpolation, float(padding), orientation, np.array(times), offsets, pins
        )

    @classmethod
    def from_lattices(
        cls,
        lattices: list[Lattice],
        times: Sequence[float] | np.ndarray,
        interpolation: str,
        padding: float,
        orientation: str,
        pins: tuple[PresetPin, ...] = (),
    ) -> Preset:
        """A preset from deformed lattices (one per normalised time)."""
        offsets = []
        for lattice in lattices:
            inverse = np.linalg.inv(lattice.matrix_world[:3, :3])
            local = lattice.displacements @ inverse.T
            offsets.append(local / lattice.box_extent_local)
        return cls(
            lattices[0].resolution,
            interpolation,
            float(padding),
            orientation,
            np.asarray(times, float),
            np.array(offsets),
            tuple(pins),
        )


def thinned_keys(
    times: np.ndarray, points: np.ndarray, limit: int = MAX_KEYS
) -> tuple[np.ndarray, float]:
    """The keys to keep when a lattice keyed at ``times`` (K,) with world control
    points ``points`` (K, ..., 3) has more keys than a preset holds: (indices of
    at most ``limit`` keys, first and last kept, evenly spread over the keys;
    largest distance (world units) from ``points`` at any of the K times to the
    kept keys' points linear between them). All of them and 0.0 when K <= limit."""
    count = len(times)
    if count <= limit:
        return np.arange(count), 0.0
    kept = np.unique(np.round(np.linspace(0, count - 1, limit)).astype(int))
    error = 0.0
    for a, b in itertools.pairwise(kept):  # one span between kept keys at a time
        w = ((times[a : b + 1] - times[a]) / (times[b] - times[a])).reshape(
            -1, *[1] * (points.ndim - 1)
        )
        between = (1 - w) * points[a] + w * points[b]
        error = max(error, float(np.linalg.norm(between - points[a : b + 1], axis=-1).max()))
    return kept, error


def _pins(value: object) -> tuple[PresetPin, ...]:
    """A preset's pins, each field checked."""
    if not isinstance(value, list) or len(value) > MAX_PINS:
        raise InputError(f"preset field 'pins': expected a list of at most {MAX_PINS} pins")
    out = []
    for i, pin in enumerate(value):
        label = f"pins[{i}]"
        if not isinstance(pin, dict):
            raise InputError(f"preset field '{label}': expected an object")
        control = _field(pin, "control", int, f"{label}.control")
        if not 0 <= control < MAX_CONTROLS:
            raise InputError(
                f"preset field '{label}.control': expected an index from 0 to {MAX_CONTROLS - 1}"
            )
        time = _field(pin, "time", (int, float), f"{label}.time")
        if not 0.0 <= time <= 1.0:
            raise InputError(f"preset field '{label}.time': expected 0 to 1, got {shown(time)}")
        target = _offsets(pin.get("target"), (3,), f"{label}.target")
        if np.abs(target - 0.5).max() > MAX_PIN_REACH + 0.5:
            raise InputError(
                f"preset field '{label}.target': more than {MAX_PIN_REACH:g} box sizes away"
            )
        weight = pin.get("weight", 1.0)
        if (
            isinstance(weight, bool)
            or not isinstance(weight, (int, float))
            or not (_finite(weight) and weight > 0)
        ):
            raise InputError(f"preset field '{label}.weight': expected a number above 0")
        out.append(PresetPin(control, float(time), tuple(float(v) for v in target), float(weight)))
    return tuple(out)


def _resolution(resolution: list) -> tuple[int, int, int]:
    if len(resolution) != 3 or not all(
        isinstance(r, int) and not isinstance(r, bool) and 2 <= r <= MAX_RESOLUTION
        for r in resolution
    ):
        raise InputError(
            f"preset field 'resolution': expected 3 integers from 2 to {MAX_RESOLUTION} "
            f"(Blender's lattice limit), got {shown(resolution)}"
        )
    check_point_count(tuple(resolution))
    return tuple(resolution)


def check_resolution(resolution: tuple[int, ...], field: str = "Resolution") -> None:
    """InputError unless ``resolution`` is 3 point counts from 2 to
    ``MAX_RESOLUTION``: Blender would clamp others quietly."""
    if len(resolution) != 3 or not all(2 <= int(r) <= MAX_RESOLUTION for r in resolution):
        size = " x ".join(str(r) for r in resolution)
        raise InputError(
            f"{field}: {size} points; a lattice has 2 to {MAX_RESOLUTION} points along "
            f"each axis (Blender's limit)"
        )


def check_point_count(
    resolution: tuple[int, int, int], field: str = "preset field 'resolution'"
) -> None:
    """InputError unless a lattice of ``resolution`` (l, m, n) fits Blender's
    limit of ``MAX_POINTS`` points in all."""
    total = int(np.prod(resolution, dtype=np.int64))
    if total > MAX_POINTS:
        size = " x ".join(str(r) for r in resolution)
        raise InputError(
            f"{field}: {size} is {total:,} points; Blender's lattices hold at most "
            f"{MAX_POINTS:,} (for example 31 x 32 x 32)"
        )


def _choice(data: dict, name: str, choices: Sequence[str]) -> str:
    value = _field(data, name, str)
    if value not in choices:
        raise InputError(f"preset field '{name}': expected one of {choices}, got {shown(value)}")
    return value


def _keys(data: dict, shape: tuple[int, ...]) -> tuple[list[float], np.ndarray]:
    """Normalised times (K,) and offsets (K, l, m, n, 3) of a preset's keys (or
    of its single ``offsets``)."""
    if "keys" not in data:
        if "offsets" not in data:
            raise InputError("preset field 'offsets': missing (or give 'keys')")
        return [0.0], _offsets(data["offsets"], shape, "offsets")[None]
    keys = data["keys"]
    if not isinstance(keys, list) or not 1 <= len(keys) <= MAX_KEYS:
        raise InputError(f"preset field 'keys': expected a list of 1 to {MAX_KEYS} keys")
    times, offsets = [], []
    for i, key in enumerate(keys):
        if not isinstance(key, dict):
            raise InputError(f"preset field 'keys[{i}]': expected an object")
        time = _field(key, "time", (int, float), f"keys[{i}].time")
        if not 0.0 <= time <= 1.0:
            raise InputError(f"preset field 'keys[{i}].time': expected 0 to 1, got {shown(time)}")
        if times and time <= times[-1]:
            raise InputError("preset field 'keys': times must increase")
        times.append(float(time))
        offsets.append(_offsets(key.get("offsets"), shape, f"keys[{i}].offsets"))
    return times, np.array(offsets)


def _field(data: dict, name: str, kind: type | tuple[type, ...], label: str | None = None):
    label = label or name
    if name not in data:
        raise InputError(f"preset field '{label}': missing")
    value = data[name]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool) or not isinstance(value, kinds):
        names = " or ".join(k.__name__ for k in kinds)
        raise InputError(f"preset field '{label}': expected {names}, got {shown(value)}")
    return value


def _offsets(value: object, shape: tuple[int, ...], label: str) -> np.ndarray:
    if not isinstance(value, list):
        raise InputError(f"preset field '{label}': expected numbers shaped {shape}")
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError, RecursionError, OverflowError):  # Overflow: a huge integer
        raise InputError(f"preset field '{label}': expected numbers shaped {shape}") from None
    if array.shape != shape:
        raise InputError(f"preset field '{label}': expected shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InputError(f"preset field '{label}': holds non-finite numbers")
    if array.size and np.abs(array).max() > MAX_OFFSET:
        raise InputError(
            f"preset field '{label}': holds {np.abs(array).max():g}, beyond the "
            f"{MAX_OFFSET:g} box sizes an offset may reach"
        )
    return array


def _finite(value: float) -> bool:
    """Whether a JSON number is finite as a float (a huge integer literal is not)."""
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False
