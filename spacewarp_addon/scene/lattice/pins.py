"""Pins: "at frame f this control goes there", stored on a Spacewarp lattice,
and the lattice solved to meet them (``kernel.pins``). A path to follow is
turned into pins along it in ``paths``.

A pin's source point is the control's captured world position at its frame.
One still lattice meets every pin it can; pins it cannot meet together (one
point of space asked to go two places at two frames) are met by keying the
lattice at each pinned frame (each frame's own smallest change), unless the
lattice must stay still, where they are met in the least-squares sense and
each pin's residual is reported.

Spaces: world. Targets (3,) in scene units; orientations as quaternions (w, x, y, z).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import bpy

import numpy as np
from bpy_extras.anim_utils import action_get_channelbag_for_slot

from ...kernel import Lattice
from ...kernel.errors import InputError
from ...kernel.pins import Pins, PinSolution, solve_pins
from ...kernel.rotation import matrix_to_quaternion, quaternion_to_matrix
from ...kernel.stretch import cell_folds
from ..blender.controls import ControlRef
from ..blender.lists import remove_item
from ..capture.samples import SampleSet, stored_samples
from .lattice_object import kernel_lattice, warp_options, write_points

#: Pins closer to their targets than this (scene units) are met exactly: only
#: misses beyond it key the lattice where pins conflict.
PIN_TOLERANCE = 1e-4
#: A pin may miss by this share of the lattice's diagonal unless told otherwise.
TOLERANCE_SHARE = 0.01

#: A followed path's narrowing below this share is a warning: the feet's
#: spacing shrinks with it while a stride's swing across does not, so below
#: about half the spacing the stepping foot passes the standing one.
NARROW_WARNING = 0.5


@dataclass(frozen=True)
class Pin:
    """Control ``control`` (a label) at scene frame ``frame`` goes to world
    ``target`` (3,), its axes to ``rotation`` (4,) when given, with ``weight``."""

    control: str
    frame: int
    target: tuple[float, float, float]
    rotation: tuple[float, float, float, float] | None = None
    weight: float = 1.0
    path: bool = False  # made by Follow Path (replaced by the next one)


def stored_pins(settings: bpy.types.PropertyGroup) -> list[Pin]:
    return [
        Pin(
            p.control,
            p.frame,
            tuple(p.target),
            tuple(p.rotation) if p.use_rotation else None,
            p.weight,
            p.from_path,
        )
        for p in settings.pins
    ]


#: True while pins are being written: their fields' update callbacks must not
#: solve half-written pins.
_storing = False


def store_pins(settings: bpy.types.PropertyGroup, pins: list[Pin]) -> None:
    """Replace the pins on a lattice's settings (saved with the file)."""
    global _storing
    _storing = True
    try:
        _write_pins(settings, pins)
    finally:
        _storing = False


def _write_pins(settings: bpy.types.PropertyGroup, pins: list[Pin]) -> None:
    settings.pins.clear()
    for pin in pins:
        item = settings.pins.add()
        item.control, item.frame, item.target = pin.control, pin.frame, pin.target
        item.use_rotation = pin.rotation is not None
        if pin.rotation is not None:
            item.rotation = pin.rotation
        item.weight, item.from_path = pin.weight, pin.path
    settings.active_pin = max(len(settings.pins) - 1, 0)


def remove_pin(settings: bpy.types.PropertyGroup, index: int) -> bool:
    """Remove pin ``index``; False when there is none there."""
    return remove_item(settings, "pins", "active_pin", index)


def _source(samples: SampleSet, pin: Pin, world: np.ndarray) -> np.ndarray:
    """The pinned control's captured world matrix (4, 4) at the pin's frame."""
    labels = [ref.label for ref in samples.controls]
    if pin.control not in labels:
        raise InputError(f"pin {pin.control}@{pin.frame}: not a control of this lattice")
    frames = samples.frames
    if not frames[0] - 1e-6 <= pin.frame <= frames[-1] + 1e-6:
        raise InputError(
            f"pin {pin.control}@{pin.frame}: outside the lattice's frames "
            f"{int(frames[0])} to {int(frames[-1])}"
        )
    if not (np.isfinite(pin.target).all() and np.isfinite(pin.weight) and pin.weight > 0):
        raise InputError(f"pin {pin.control}@{pin.frame}: its target and weight must be finite")
    index = int(np.argmin(np.abs(frames - pin.frame)))
    return world[index, labels.index(pin.control)]


def kernel_pins(samples: SampleSet, pins: list[Pin]) -> Pins:
    """The kernel's pins (source points and targets) of stored pins."""
    world = samples.world_matrices()
    sources = np.array([_source(samples, pin, world) for pin in pins]).reshape(-1, 4, 4)
    rotations = sources[:, :3, :3] / np.linalg.norm(sources[:, :3, :3], axis=1)[:, None, :]
    oriented = np.array([pin.rotation is not None for pin in pins], dtype=bool)
    targets = np.array(
        [quaternion_to_matrix(np.array([p.rotation]))[0] if p.rotation else np.eye(3) for p in pins]
    ).reshape(-1, 3, 3)
    return Pins(
        sources[:, :3, 3].copy(),
        np.array([pin.target for pin in pins], dtype=float).reshape(-1, 3),
        np.array([pin.weight for pin in pins], dtype=float),
        rotations if oriented.any() else None,
        targets if oriented.any() else None,
        oriented if oriented.any() else None,
    )


@dataclass
class PinReport:
    """How the pins were met: each pin's residual (scene units) and turn
    (degrees), the frames the lattice was keyed at (none: still), the share of
    the first change applied where a full one folded a cell, the ``tolerance``
    (scene units) a pin may miss by, and for a followed path the share of the
    lattice's width kept (``narrowing``, below 1 where the path turns tighter
    than the lattice is wide)."""

    pins: list[Pin]
    residuals: list[float]
    turns: list[float]
    keyed_frames: list[int] = field(default_factory=list)
    damping: float = 1.0
    folded: bool = False
    tolerance: float = PIN_TOLERANCE
    narrowing: float = 1.0
    lattice_points: tuple = ()  # the lattice's resolution, for the hints
    still: bool = False  # one still lattice asked for pins at several frames
    folded_cells: int = 0  # cells folded (``cell_folds``: Check Lattice's test), at most
    #: A followed path shorter than the travel: how far (scene units) and on
    #: how many frames the motion runs past its end, the path's length.
    past_end: float = 0.0
    past_end_frames: list[int] = field(default_factory=list)
    path_length: float = 0.0

    @property
    def met(self) -> bool:
        return self.past_end <= self.tolerance and all(r <= self.tolerance for r in self.residuals)

    @property
    def crossing(self) -> bool:
        """Narrowed so far that the legs, their spacing kept at this share
        while a stride's swing is not, would cross (``NARROW_WARNING``)."""
        return self.narrowing < NARROW_WARNING

    def narrowing_note(self) -> str:
        """The narrowing in words ("" for none)."""
        if self.narrowing >= 1.0:
            return ""
        note = (
            f"narrowed to {self.narrowing:.0%} across the travel where the path turns "
            "tighter than the lattice is wide"
        )
        if self.crossing:
            note += f" (below {NARROW_WARNING:.0%}: the feet may cross; a wider turn would help)"
        return note

    def past_end_line(self) -> str:
        """The path-too-short miss in words ("" when the path is long enough)."""
        if self.past_end <= self.tolerance:
            return ""
        frames = self.past_end_frames
        return (
            f"the path ({self.path_length:.3g} units) is shorter than the motion's travel: "
            f"its last {self.past_end:.3g} units run past the path's end, on {len(frames)} "
            f"frames ({frames[0]} to {frames[-1]}); a longer path or fewer frames would help"
        )

    def extra_warnings(self) -> list[dict]:
        """Report warnings beyond the pins': the path too short, a narrowing
        that makes the legs cross."""
        out = []
        if self.past_end_line():
            out.append(
                {
                    "kind": "pin missed",
                    "control": self.pins[0].control if self.pins else "",
                    "distance": self.past_end,
                    "note": self.past_end_line(),
                    "frames": list(self.past_end_frames),
                }
            )
        if self.crossing:
            out.append(
                {
                    "kind": "narrowed",
                    "narrowing": self.narrowing,
                    "note": self.narrowing_note(),
                    "frames": [],
                }
            )
        return out

    def misses(self) -> list[str]:
        """One line per pin missed by more than the tolerance: which pin, by
        how much, and what would help."""
        lines = []
        for pin, residual in zip(self.pins, self.residuals, strict=True):
            if residual > self.tolerance:
                what = "path pin" if pin.path else "pin"
                lines.append(
                    f"{what} {pin.control}@{pin.frame} missed by {residual:.3g} units "
                    f"(tolerance {self.tolerance:.3g}): {self._hint()}"
                )
        if self.past_end_line():
            lines.insert(0, self.past_end_line())
        return lines

    def _hint(self) -> str:
        if self.damping < 1.0 or self.folded:
            along = max(self.lattice_points, default=4)
            return (
                "meeting it would fold the lattice; a finer lattice (more than "
                f"{along} points along the motion) or pins further apart would help"
            )
        if self.still:
            return (
                "one still lattice cannot meet it with the others; let the lattice be keyed "
                "(no Still Lattice / --still-lattice) or a finer lattice would help"
            )
        return "a finer lattice would help"

    def as_dict(self) -> dict:
        return {
            "pins": [
                {
                    "control": p.control,
                    "frame": p.frame,
                    "target": list(p.target),
                    "residual": r,
                    "turn_residual": t,
                    "met": r <= self.tolerance,
                }
                for p, r, t in zip(self.pins, self.residuals, self.turns, strict=True)
            ],
            "keyed_frames": self.keyed_frames,
            "damping": self.damping,
            "folded": self.folded,
            "folded_cells": self.folded_cells,
            "tolerance": self.tolerance,
            "narrowing": self.narrowing,
            **({"narrowing_note": self.narrowing_note()} if self.narrowing < 1.0 else {}),
            **(
                {"past_end": self.past_end, "path_length": self.path_length}
                if self.past_end_line()
                else {}
            ),
            "missed": self.misses(),
        }

    def summary(self) -> str:
        worst = max(self.residuals, default=0.0)
        how = f"keyed at {len(self.keyed_frames)} frames" if self.keyed_frames else "still"
        text = f"{len(self.pins)} pins, lattice {how}, largest miss {worst:.3g} units"
        if self.narrowing < 1.0:
            text += f"; {self.narrowing_note()}"
        if self.folded:
            text += f"; the lattice folds ({self.folded_cells} cells)"
        misses = self.misses()
        if misses:
            more = f" (and {len(misses) - 1} more)" if len(misses) > 1 else ""
            text += f"; {misses[0]}{more}"
        return text


def _point_paths(data: bpy.types.Lattice) -> list[str]:
    return [f"points[{i}].co_deform" for i in range(len(data.points))]


def clear_point_keys(data: bpy.types.Lattice) -> None:
    """Remove the keys of the lattice data's point positions (an earlier solve's)."""
    adt = data.animation_data
    if adt is None or adt.action is None:
        return
    bag = action_get_channelbag_for_slot(adt.action, adt.action_slot)
    if bag is None:
        return
    paths = set(_point_paths(data))
    for fcurve in [fc for fc in bag.fcurves if fc.data_path in paths]:
        bag.fcurves.remove(fcurve)


def _key_points(
    ob: bpy.types.Object, lattices: Sequence[Lattice], frames: np.ndarray | None
) -> None:
    data = ob.data
    paths = _point_paths(data)
    for lattice, frame in zip(lattices, frames, strict=True):
        write_points(ob, lattice)
        for path in paths:
            data.keyframe_insert(path, frame=frame)


def solve_lattice(
    context: bpy.types.Context,
    lattice_object: bpy.types.Object,
    still: bool | None = None,
    tolerance: float | None = None,
) -> PinReport:
    """Solve the lattice to meet its pins (InputError, nothing changed, when they
    cannot be solved). ``still`` None takes the lattice's setting; a pin may
    miss by ``tolerance`` (scene units; None: ``TOLERANCE_SHARE`` of the
    lattice's diagonal) before the report counts it missed."""
    settings = lattice_object.spacewarp
    pins = stored_pins(settings)
    if not pins:
        raise InputError(f"'{lattice_object.name}' has no pins: add one first")
    samples = stored_samples(lattice_object)
    kernel = kernel_pins(samples, pins)
    still = settings.still_lattice if still is None else still
    base = kernel_lattice(lattice_object, **warp_options(settings))
    together = solve_pins(base, kernel)
    frames = sorted({pin.frame for pin in pins})
    # Keyed only for pins that conflict: where folds held the still solve back,
    # each frame alone would be held back as much.
    conflict = together.residuals.max() > PIN_TOLERANCE and together.damping >= 1.0
    tolerance = TOLERANCE_SHARE * base.diagonal if tolerance is None else float(tolerance)
    if still or len(frames) == 1 or not conflict:
        clear_point_keys(lattice_object.data)
        write_points(lattice_object, together.lattice)
        return _report(pins, [together], [], tolerance, still and len(frames) > 1)
    # One offset set per pinned frame, keyed: each frame's own smallest change.
    solutions = []
    for frame in frames:
        chosen = [i for i, pin in enumerate(pins) if pin.frame == frame]
        solutions.append(solve_pins(base, _subset(kernel, chosen)))
    clear_point_keys(lattice_object.data)
    _key_points(lattice_object, [s.lattice for s in solutions], frames)
    context.scene.frame_set(context.scene.frame_current)
    return _report(pins, solutions, frames, tolerance)


def solve_live(context: bpy.types.Context, lattice_object: bpy.types.Object) -> PinReport | None:
    """Solve the pins of a lattice whose live preview is on (the preview then
    shows the result); None when it is off or the pins cannot be solved now
    (the panel's Solve Pins says why)."""
    settings = getattr(lattice_object, "spacewarp", None)
    if _storing or settings is None or not settings.preview or not len(settings.pins):
        return None
    try:
        return solve_lattice(context, lattice_object)
    except InputError:
        return None


def _subset(pins: Pins, chosen: np.ndarray) -> Pins:
    def take(a: np.ndarray):
        return None if a is None else a[chosen]

    return Pins(
        pins.points[chosen],
        pins.targets[chosen],
        pins.weights[chosen],
        take(pins.rotations),
        take(pins.target_rotations),
        take(pins.oriented),
    )


def _report(
    pins: list[Pin],
    solutions: list[PinSolution],
    frames: np.ndarray | None,
    tolerance: float,
    still: bool = False,
):
    """The PinReport of pins (list[Pin]) met by solutions, keyed at ``frames``
    (none: one still lattice, ``still`` when it was asked to be)."""
    if not frames:
        (solution,) = solutions
        residuals, turns = solution.residuals.tolist(), solution.turn_residuals.tolist()
    else:
        residuals, turns = [0.0] * len(pins), [0.0] * len(pins)
        for frame, solution in zip(frames, solutions, strict=True):
            chosen = [i for i, pin in enumerate(pins) if pin.frame == frame]
            for j, i in enumerate(chosen):
                residuals[i] = float(solution.residuals[j])
                turns[i] = float(solution.turn_residuals[j])
    return PinReport(
        pins,
        residuals,
        turns,
        list(frames),
        min(s.damping for s in solutions),
        any(s.folded for s in solutions),
        tolerance,
        folded_cells=max(int(cell_folds(s.lattice).sum()) for s in solutions),
        lattice_points=solutions[0].lattice.resolution,
        still=still,
    )


def current_world(context: bpy.types.Context, ref: ControlRef) -> np.ndarray:
    """(4, 4) the control's world matrix as Blender evaluates it now."""
    ob = ref.object().evaluated_get(context.evaluated_depsgraph_get())
    world = np.array(ob.matrix_world, dtype=float)
    if ref.is_bone:
        world = world @ np.array(ob.pose.bones[ref.bone_name].matrix, dtype=float)
    return world


def pin_where_it_is(
    context: bpy.types.Context, lattice_object: bpy.types.Object, ref: ControlRef
) -> Pin:
    """Pin a control at the current frame where it is now, replacing a pin of
    it at that frame (a control dragged in the viewport while the preview is on)."""
    world = current_world(context, ref)
    pin = Pin(ref.label, int(context.scene.frame_current), tuple(float(v) for v in world[:3, 3]))
    samples = stored_samples(lattice_object)
    _source(samples, pin, samples.world_matrices())  # checks it
    settings = lattice_object.spacewarp
    kept = [p for p in stored_pins(settings) if (p.control, p.frame) != (pin.control, pin.frame)]
    store_pins(settings, [*kept, pin])
    return pin


def add_pin(
    context: bpy.types.Context,
    lattice_object: bpy.types.Object,
    control: str,
    to_cursor: bool = False,
    with_rotation: bool = False,
    weight: float = 1.0,
) -> Pin:
    """Pin ``control`` (a label) at the current frame where it is now (after the
    animator moved it) or at the 3D cursor; with its orientation if asked."""
    samples = stored_samples(lattice_object)
    if control not in [ref.label for ref in samples.controls]:
        raise InputError(f"{control}: not a control of '{lattice_object.name}'")
    world = current_world(context, ControlRef.parse(control))
    target = np.array(context.scene.cursor.location) if to_cursor else world[:3, 3]
    rotation = None
    if with_rotation:
        axes = world[:3, :3] / np.linalg.norm(world[:3, :3], axis=0)
        rotation = tuple(float(v) for v in matrix_to_quaternion(axes[None])[0])
    pin = Pin(
        control,
        int(context.scene.frame_current),
        tuple(float(v) for v in target),
        rotation,
        weight,
    )
    _source(samples, pin, samples.world_matrices())  # checks it
    store_pins(lattice_object.spacewarp, [*stored_pins(lattice_object.spacewarp), pin])
    return pin
