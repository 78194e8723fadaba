"""Writing a warp into F-curves: the key-keeping bake with its fallbacks, the
every-frame bake, the correction passes for controls that follow others
through constraints, and the report."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import bpy

import numpy as np

from ...kernel.channels import (
    DEFAULT_LOCATION_TOLERANCE,
    DEFAULT_ROTATION_TOLERANCE,
    channel_tolerance,
    rotation_matrices,
)
from ...kernel.rotation import rotation_angle
from ..blender import compat
from ..blender.actions import (
    NonFiniteKeys,
    channelbag,
    copy_cycles,
    evaluate,
    read_keys,
    repeats_plainly,
    write_keys,
)
from ..blender.controls import ControlRef, bones_by_armature, editable_problem, object_controls
from ..capture.samples import SampleSet, capture, dependency_bones
from ..solve.between_frames import BetweenFrames
from ..solve.warp import ChangedComponent, ControlSolution, WarpSolution, solve
from ._affine_keys import affine_fits
from ._curve_errors import curve_errors, many_curve_errors
from ._followers import check_frames, missed, predicted_followers
from ._keyfit import ChannelFit, keep_keys, new_channel, write_every_frame

#: Correction passes for controls whose parents move through constraints.
MAX_PASSES = 3


@dataclass
class ControlReport:
    """One control after a bake: its keys, its channels, how close it got.

    ``curve_position_error`` (scene units) and ``curve_rotation_error``
    (degrees) are the largest errors of the F-curves written, at every frame
    and, where ``between_frames``, at every quarter frame (against the source
    evaluated there);
    ``max_position_error`` and ``max_rotation_error`` the solve's own miss of
    the warp's target, which only locked, driven or constrained channels make.
    """

    label: str
    keys_before: int
    keys_after: int
    max_position_error: float
    max_rotation_error: float
    channels: list  # ChannelFit of every channel component written
    notes: list[str]
    curve_position_error: float = 0.0
    curve_rotation_error: float = 0.0
    between_frames: bool = False

    @property
    def channels_written(self) -> list[str]:
        return [f"{c.path}[{c.index}]" for c in self.channels]

    @property
    def fell_back(self) -> list[str]:
        """Channels that needed more than their own keys, and how they got it."""
        return [f"{c.path}[{c.index}]: {c.method}" for c in self.channels if c.fell_back]

    def as_dict(self) -> dict:
        return {
            "label": self.label,
            "keys_before": self.keys_before,
            "keys_after": self.keys_after,
            "curve_position_error": self.curve_position_error,
            "curve_rotation_error": self.curve_rotation_error,
            "measured_between_frames": self.between_frames,
            "solve_position_miss": self.max_position_error,
            "solve_rotation_miss": self.max_rotation_error,
            "channels": [c.as_dict() for c in self.channels],
            "fell_back": self.fell_back,
            "notes": self.notes,
        }


@dataclass
class BakeReport:
    """What a bake did, per control, and the warnings of the warp. Lengths are
    in scene units; ``unit_system`` and ``scale_length`` (metres per unit, 1 with
    no unit system) are the scene's, for stating them with their unit."""

    controls: list[ControlReport] = field(default_factory=list)
    outside_frames: dict[str, list[int]] = field(default_factory=dict)
    folded_frames: dict[str, list[int]] = field(default_factory=dict)
    passes: int = 1
    unit_system: str = "METRIC"
    scale_length: float = 1.0
    plants: object = None  # PlantReport, or None where no feet were kept planted
    #: target LAYER: object name -> its Spacewarp layer tracks, bottom first,
    #: and what the animator should know of the layer's influence
    layers: dict = field(default_factory=dict)
    layer_note: str = ""
    #: Why the bake changed nothing, for the user ("" when it wrote something).
    unchanged: str = ""
    #: How the source was captured: control label -> "F-curves" or "frames (why)".
    captured: dict[str, str] = field(default_factory=dict)

    def length(self, value: float) -> str:
        """A length in scene units with its unit: millimetres below a metre in
        metric scenes ("0.93 mm"), Blender's own units in imperial ones."""
        metres = value * self.scale_length
        if self.unit_system == "METRIC":
            return f"{metres:.3g} m" if metres >= 1.0 else f"{metres * 1000.0:.3g} mm"
        if self.unit_system == "IMPERIAL":
            return bpy.utils.units.to_string("IMPERIAL", "LENGTH", metres, precision=3)
        return f"{value:.3g} units"

    @property
    def curve_position_error(self) -> float:
        return max((c.curve_position_error for c in self.controls), default=0.0)

    @property
    def curve_rotation_error(self) -> float:
        return max((c.curve_rotation_error for c in self.controls), default=0.0)

    def summary(self) -> str:
        written = sum(1 for c in self.controls if c.channels_written)
        where = "frames"
        if any(c.between_frames for c in self.controls):
            where = "frames and quarter frames"
        text = (
            f"Baked {written} of {len(self.controls)} controls (largest curve error "
            f"{self.length(self.curve_position_error)}, {self.curve_rotation_error:.3g} deg "
            f"at {where})"
        )
        fell_back = sum(len(c.fell_back) for c in self.controls)
        if fell_back:
            text += f"; {fell_back} channels fell back"
        limited = [c for c in self.controls if c.notes]
        if limited:
            misses = ", ".join(f"{c.label} {self.length(c.max_position_error)}" for c in limited)
            text += f"; limited (distance from the target): {misses}"
        plants = self.plants is not None and self.plants.enabled and not self.unchanged
        if plants and self.plants.contacts:  # nothing written: nothing planted
            text += f"; {self.plants_summary()}"
        if self.layers:
            tracks = ", ".join(f"{ob}: {', '.join(t)}" for ob, t in self.layers.items())
            text += f"; as a layer ({tracks})"
            text += f"; {self.layer_note}" if self.layer_note else ""
        if self.plants is not None and self.plants.enabled and self.plants.notes():
            text += f"; {self.plants.notes()}"
        if self.outside_frames:
            text += f"; outside the lattice: {', '.join(self.outside_frames)}"
        if self.folded_frames:
            text += f"; lattice folds at: {', '.join(self.folded_frames)}"
        if self.unchanged:
            text += f"; nothing changed: {self.unchanged}"
        return text

    def missed(self, location_tolerance: float, rotation_tolerance: float) -> list[str]:
        """Labels of the limited controls (locked, driven, constrained ...) whose
        solve misses the warp's target by more than the tolerances (scene units,
        degrees): the report's "limited (distance from the target)" above them."""
        return [
            c.label
            for c in self.controls
            if c.notes
            and (
                c.max_position_error > location_tolerance
                or c.max_rotation_error > rotation_tolerance
            )
        ]

    def plants_summary(self) -> str:
        """What keeping the feet planted did, in a phrase."""
        plants = self.plants
        held = sum(plants.contacts.values())
        text = f"feet planted: {held} contacts of {len(plants.contacts)} feet held"
        written = {c.label for c in self.controls if c.channels_written}
        for root, frames in plants.lowered.items():
            if root not in written:  # locked: the lowering was never written
                continue
            lowest = self.length(plants.max_lowering[root])
            text += f", {root} lowered on {len(frames)} frames (at most {lowest}) to reach"
        for foot, frames in plants.out_of_reach.items():
            text += f", {foot} out of reach on {len(frames)} frames"
        return text

    def capture_summary(self) -> str:
        """Which controls were captured from their F-curves and which by
        stepping frames (and why), in a line; empty when not known."""
        if not self.captured:
            return ""
        curves = [label for label, how in self.captured.items() if how == "F-curves"]
        stepped = [f"{label} {how}" for label, how in self.captured.items() if how != "F-curves"]
        text = f"Captured from F-curves: {', '.join(curves) or 'none'}"
        return text + (f"; by stepping frames: {', '.join(stepped)}" if stepped else "")

    def as_text(self) -> str:
        lines = [self.summary(), ""]
        if self.captured:
            lines[1:1] = [self.capture_summary()]
        for c in self.controls:
            line = (
                f"{c.label}: keys {c.keys_before} -> {c.keys_after}, curve error "
                f"{self.length(c.curve_position_error)}, {c.curve_rotation_error:.3g} deg"
            )
            if c.notes:
                line += (
                    f"; from the target {self.length(c.max_position_error)}, "
                    f"{c.max_rotation_error:.3g} deg"
                )
            lines.append(line)
            lines.extend(f"    fell back: {channel}" for channel in c.fell_back)
            lines.extend(f"    {f.path}[{f.index}]: {f.note}" for f in c.channels if f.note)
            lines.extend(f"    {note}" for note in c.notes)
        return "\n".join(lines)


def _key_count(ref: ControlRef) -> int:
    return sum(len(fc.keyframe_points) for fc in ref.transform_fcurves())


def check_writable(refs: list[ControlRef]) -> str | None:
    """Why the controls' animation cannot be written, or None."""
    for ob in {ref.object() for ref in refs}:
        problem = editable_problem(ob)
        if problem:
            return problem
    return None


@dataclass(frozen=True)
class BakeSettings:
    """How a bake writes: ``mode`` KEEP_KEYS or ALL_FRAMES, ``fallback`` REFINE or
    CHANNEL, tolerances in scene units (already divided by the unit scale) and
    degrees, whether ALL_FRAMES simplifies what it bakes, and ``target``: ACTION
    writes into the active actions, LAYER onto NLA layer tracks over them
    (``layer``)."""

    mode: str = "KEEP_KEYS"
    fallback: str = "REFINE"
    location_tolerance: float = DEFAULT_LOCATION_TOLERANCE
    rotation_tolerance: float = DEFAULT_ROTATION_TOLERANCE
    simplify: bool = False
    target: str = "ACTION"

    @property
    def sparse(self) -> bool:
        """Whether the curves written may have fewer keys than frames."""
        return self.mode != "ALL_FRAMES" or self.simplify

    def tolerance(self, channel: str, index: int) -> float:
        """The value tolerance of one F-curve component; rotations are checked
        again as whole rotations."""
        return channel_tolerance(channel, index, self.location_tolerance, self.rotation_tolerance)


def _fit_component(
    fcurve: bpy.types.FCurve,
    existed: bool,
    frames: np.ndarray,
    values: np.ndarray,
    tolerance: float,
    settings: BakeSettings,
    path: str,
    index: int,
    between: tuple[np.ndarray, np.ndarray] | None,
):
    if settings.mode == "ALL_FRAMES":
        simplify_tolerance = tolerance if settings.simplify else None
        if simplify_tolerance is not None and path == "location":
            # Simplify bounds the distance: three components each within the
            # tolerance / sqrt(3) keep the position within the tolerance.
            simplify_tolerance /= np.sqrt(3.0)
        return write_every_frame(fcurve, frames, values, path, index, simplify_tolerance, between)
    if not existed:
        return new_channel(fcurve, frames, values, tolerance, path, index, between)
    return keep_keys(fcurve, frames, values, tolerance, settings.fallback, path, index, between)


def _between_values(
    between: BetweenFrames | None, solution: ControlSolution, name: str, index: int
):
    """(frames, values) of one channel component between frames from the warp
    there (a ``BetweenFrames``), or None: none for this control, or an
    axis-angle rotation (whose sign the two solves may choose apart)."""
    if between is None or solution.ref not in between.solutions:
        return None
    channels = between.solutions[solution.ref].channels
    if name == "location":
        return between.frames, channels.location[:, index]
    if name == "scale":
        return between.frames, channels.scale[:, index]
    if name != channels.rotation_path or channels.rotation_mode == "AXIS_ANGLE":
        return None
    values = channels.rotation[:, index]
    if channels.rotation_mode == "QUATERNION":
        # The hemisphere of the frame before each: one continuous rotation.
        whole = solution.channels.rotation
        before = np.repeat(np.arange(len(whole) - 1), len(between.frames) // (len(whole) - 1))
        sign = np.sign(np.einsum("ij,ij->i", channels.rotation, whole[before]))
        values = values * np.where(sign == 0, 1.0, sign)
    return between.frames, values


def _rotation_error(
    solution: ControlSolution, fcurves: dict, frames: np.ndarray, fits: dict | None = None
) -> float:
    """Largest angle (degrees) between the rotation the F-curves give and the
    target; ``fits`` ((channel, index) -> ChannelFit) give what a curve plays
    where its fit measured it (``ChannelFit.played``), as the report takes it."""
    new = solution.channels
    path = new.rotation_path
    values = new.rotation.copy()
    for i in range(values.shape[1]):
        fcurve = fcurves.get((path, i))
        played = fits[(path, i)].played if fits and (path, i) in fits else None
        if played is not None:
            values[:, i] = played
        elif fcurve is not None:
            values[:, i] = evaluate(fcurve, frames)
    got = rotation_matrices(values, new.rotation_mode)
    want = rotation_matrices(new.rotation, new.rotation_mode)
    return float(rotation_angle(got, want).max())


def write_solutions(
    solutions: list[ControlSolution],
    frames: np.ndarray,
    settings: BakeSettings = BakeSettings(),
    between: BetweenFrames | None = None,
) -> dict:
    """Write the channels the warp changes, in the bake's mode; ``between``
    (a ``BetweenFrames`` or None) gives the targets between frames of the
    controls it holds. Returns {label: [ChannelFit]}."""
    return {s.ref.label: _write_solution(s, frames, settings, between) for s in solutions}


class OriginalKeys(NamedTuple):
    """One channel component's keys as they were before the bake wrote any
    (read for Keep Keys only: it puts them back or fits from them; else None),
    and whether it had keys."""

    keys: dict | None
    existed: bool


@dataclass(frozen=True)
class ComponentCurves:
    """The F-curves of one control's changed components, as the bake found them.

    Attributes:
        bag: the control's channelbag.
        originals: (channel, index) -> its ``OriginalKeys``.
        fcurves: (channel, index) -> its F-curve (made where missing).
    """

    bag: object
    originals: dict[tuple[str, int], OriginalKeys]
    fcurves: dict[tuple[str, int], object]


#: The rotation refit halves the components' tolerance until the whole rotation
#: is within its own. Below this share of the bake's tolerance (the fourth
#: halving, 1/16) keeping the keys has stopped paying: that try rewrites the
#: components from every frame (the channel fallback, which follows the
#: targets closely) and is the last, so a rotation that cannot be met costs
#: four refits, not an endless loop.
LAST_REFIT_SHARE = 0.1


@dataclass(frozen=True)
class _ComponentFitter:
    """Fits one control's changed components into their F-curves (see ``_fit_component``)."""

    solution: ControlSolution
    frames: np.ndarray
    settings: BakeSettings
    between: object  # a BetweenFrames or None
    curves: ComponentCurves

    def fit(
        self, component: ChangedComponent, shrink: float = 1.0, settings: BakeSettings | None = None
    ) -> ChannelFit:
        """The fit of ``component`` at ``shrink`` times the bake's tolerance,
        with ``settings``' mode and fallback (default the bake's)."""
        name, index, values = component
        tolerance = shrink * self.settings.tolerance(name, index)
        existed = self.curves.originals[(name, index)].existed
        inner = _between_values(self.between, self.solution, name, index)
        fcurve = self.curves.fcurves[(name, index)]
        return _fit_component(
            fcurve,
            existed,
            self.frames,
            values,
            tolerance,
            settings or self.settings,
            name,
            index,
            inner,
        )


def _write_solution(
    solution: ControlSolution,
    frames: np.ndarray,
    settings: BakeSettings,
    between: BetweenFrames | None,
) -> list:
    """The ``ChannelFit`` of every channel component of one control the warp
    changes; NonFiniteKeys (nothing written) where the warp is not a number."""
    if not np.isfinite(solution.channels.components()).all():
        raise NonFiniteKeys(
            f"the warp of {solution.ref.label} is not a finite number at some frame "
            "(a singular transform on the way)"
        )
    components = solution.changed_components(settings.tolerance)
    if not components:
        return []
    ref = solution.ref
    curves = _component_curves(ref, components, settings)
    fitter = _ComponentFitter(solution, frames, settings, between, curves)
    exact = _exact_fits(solution, components, curves, frames, settings)
    others = [c for c in components if c.key not in exact]
    unrolled = _unroll_broken_cycles(curves.fcurves, curves.originals, others, settings)
    results = {c.key: exact.get(c.key) or fitter.fit(c) for c in components}
    rotation = [
        c for c in components if c.channel == solution.channels.rotation_path and c.key not in exact
    ]
    if settings.mode == "KEEP_KEYS":
        _refit_rotation(fitter, rotation, results)
    added = _cycle_new_channels(ref, curves.fcurves, curves.originals, components, settings)
    for key, note in {**unrolled, **added}.items():
        results[key] = dataclasses.replace(results[key], note=note)
    return list(results.values())


def _exact_fits(
    solution: ControlSolution,
    components: Sequence[tuple],
    curves: ComponentCurves,
    frames: np.ndarray,
    settings: BakeSettings,
) -> dict:
    """{(channel, index): ChannelFit} of the components an affine warp maps
    exactly, written (Keep Keys only; none otherwise)."""
    if settings.mode != "KEEP_KEYS":
        return {}
    sources = _group_sources(curves.bag, solution.ref, solution, curves.fcurves)
    return affine_fits(
        solution,
        components,
        {**sources.fcurves, **curves.fcurves},
        {**sources.originals, **curves.originals},
        frames,
        settings.tolerance,
        lambda name, index, keys, error: ChannelFit(name, index, keys, keys, error, "affine"),
    )


def _refit_rotation(fitter: _ComponentFitter, rotation: list, results: dict) -> None:
    """Components within tolerance can still make a rotation that is not: refit
    the ``rotation`` components (into ``results``) tighter, from their original
    keys, until the whole rotation is."""
    solution, settings, curves = fitter.solution, fitter.settings, fitter.curves
    shrink = 1.0
    while rotation:
        rotation_curves = {c.key: curves.fcurves[c.key] for c in rotation}
        error = _rotation_error(solution, rotation_curves, fitter.frames, results)
        if error <= settings.rotation_tolerance:
            break
        shrink /= 2.0
        last = shrink <= LAST_REFIT_SHARE
        fallback = BakeSettings("KEEP_KEYS", "CHANNEL") if last else settings
        for component in rotation:
            write_keys(curves.fcurves[component.key], curves.originals[component.key].keys)
            results[component.key] = fitter.fit(component, shrink, fallback)
        if last:
            break


def _component_curves(
    ref: ControlRef, components: Sequence[tuple], settings: BakeSettings
) -> ComponentCurves:
    """The ``ComponentCurves`` of one control's changed components."""
    bag = channelbag(ref.object(), create=True)
    originals, curves = {}, {}
    for name, index, _ in components:
        path = ref.data_path_prefix + name
        fcurve = bag.fcurves.find(path, index=index)
        existed = fcurve is not None and len(fcurve.keyframe_points) > 0
        fcurve = fcurve or compat.ensure_fcurve(bag, path, index, ref.group_name)
        keys = read_keys(fcurve) if settings.mode == "KEEP_KEYS" else None
        originals[(name, index)] = OriginalKeys(keys, existed)
        curves[(name, index)] = fcurve
    return ComponentCurves(bag, originals, curves)


def _unroll_broken_cycles(
    curves: dict, originals: dict, components: Sequence[tuple], settings: BakeSettings
) -> dict:
    """Drop the Cycles modifier of curves that repeat plainly but whose warped
    motion no longer does (it would jump at every loop): past the range they
    then hold. Returns {(channel, index): note} of those."""
    notes = {}
    for name, index, values in components:
        fcurve = curves[(name, index)]
        if not originals[(name, index)].existed or not repeats_plainly(fcurve):
            continue
        if abs(values[-1] - values[0]) > settings.tolerance(name, index):
            for modifier in [m for m in fcurve.modifiers if m.type == "CYCLES"]:
                fcurve.modifiers.remove(modifier)
            notes[(name, index)] = (
                "cycle unrolled: the warped motion does not repeat (it holds past the range)"
            )
    return notes


def _cycle_new_channels(
    ref: ControlRef,
    curves: dict,
    originals: dict,
    components: Sequence[tuple],
    settings: BakeSettings,
) -> dict:
    """Give new channels of a control whose channels repeat plainly the same
    Cycles modifier, where their warped motion repeats too. Returns
    {(channel, index): note} of those."""
    template = next((fc for fc in ref.transform_fcurves() if repeats_plainly(fc)), None)
    notes = {}
    if template is None:
        return notes
    for name, index, values in components:
        if originals[(name, index)].existed:
            continue
        if abs(values[-1] - values[0]) <= settings.tolerance(name, index):
            copy_cycles(template, curves[(name, index)])
            notes[(name, index)] = "new channel: cycles like the control's others"
    return notes


class GroupSources(NamedTuple):
    """The components of the channels an affine map can mix that the warp
    leaves alone (the sources of the others), as they are before any write:
    (channel, index) -> F-curve, and -> its ``OriginalKeys``."""

    fcurves: dict[tuple[str, int], object]
    originals: dict[tuple[str, int], OriginalKeys]


def _group_sources(
    bag: bpy.types.ActionChannelbag, ref: ControlRef, solution: ControlSolution, curves: dict
) -> GroupSources:
    """The ``GroupSources`` of one control: the keyed components not in
    ``curves`` (the changed ones) of its location and quaternion channels."""
    found, keys = {}, {}
    widths = {"location": 3, "rotation_quaternion": 4}
    for name, width in widths.items():
        if name not in solution.writable:
            continue
        for index in range(width):
            if (name, index) in curves:
                continue
            fcurve = bag.fcurves.find(ref.data_path_prefix + name, index=index)
            if fcurve is not None and len(fcurve.keyframe_points):
                found[(name, index)] = fcurve
                keys[(name, index)] = OriginalKeys(read_keys(fcurve), True)
    return GroupSources(found, keys)


def _constraint_targets(
    owner: bpy.types.Object | bpy.types.PoseBone, con: bpy.types.Constraint
) -> list[tuple]:
    """(target object, subtarget) pairs through which ``con`` can move its owner.

    Influences and Armature target weights are read as Blender evaluated them at
    the current frame (drivers included): a parent switch set to another parent
    does not follow the warped one.
    """
    if not con.enabled or con.influence == 0:
        return []
    if con.type == "ARMATURE":
        return [(t.target, t.subtarget) for t in con.targets if t.target and t.weight != 0]
    target = getattr(con, "target", None)
    return [(target, getattr(con, "subtarget", ""))] if target is not None else []


def _bones_moved_by_constraints(
    ob: bpy.types.Object, controls: set[str], moved_objects: set[str]
) -> set[str]:
    """Bones of armature ``ob`` that move with the warp through a constraint (or
    hang below such a bone): the hierarchy model does not predict them. A bone
    that hangs below a control counts too when a constraint of its own follows
    a moved bone (Rigify's spine follows the chest, while it hangs below the torso)."""
    bones = ob.data.bones
    children = {b.name: [c.name for c in b.children] for b in bones}

    def with_descendants(names: Sequence[str]):
        out, stack = set(), list(names)
        while stack:
            name = stack.pop()
            if name not in out:
                out.add(name)
                stack.extend(children[name])
        return out

    hierarchy = with_descendants(controls)
    by_constraint: set[str] = set()
    while True:
        moved = hierarchy | by_constraint
        found = set()
        for pb in ob.pose.bones:
            if pb.name in by_constraint:
                continue
            for con in pb.constraints:
                for target, subtarget in _constraint_targets(pb, con):
                    if target.name in moved_objects or (
                        target == ob and (not subtarget or subtarget in moved)
                    ):
                        found.add(pb.name)
        if not found:
            return by_constraint
        by_constraint |= with_descendants(found)


def controls_at_risk(samples: SampleSet) -> list[ControlRef]:
    """Controls whose parent may move through a constraint (or, for objects, a
    bone parent) in a way the hierarchy alone does not predict: the bake must
    look at their evaluated result and correct it."""
    controls_by_armature = bones_by_armature(samples.controls)
    moved_objects = set(object_controls(samples.controls))
    risky = []
    unpredicted = {
        name: _bones_moved_by_constraints(bpy.data.objects[name], set(bones), moved_objects)
        for name, bones in controls_by_armature.items()
    }
    for ref in samples.controls:
        ob = ref.object()
        if ref.is_bone:
            ancestors = {p.name for p in ob.data.bones[ref.bone_name].parent_recursive}
            if ancestors & unpredicted[ref.object_name]:
                risky.append(ref)
            continue
        parent = ob.parent
        if parent is None:
            continue
        bone_parent = parent.name in controls_by_armature and ob.parent_type != "OBJECT"
        follows = parent.name not in moved_objects and any(
            target.name in moved_objects or target.name in controls_by_armature
            for con in parent.constraints
            for target, _ in _constraint_targets(parent, con)
        )
        if bone_parent or follows:
            risky.append(ref)
    return risky


def _errors(solution: ControlSolution, actual: np.ndarray):
    position = np.linalg.norm(actual[:, :3, 3] - solution.target[:, :3, 3], axis=1)
    return position, rotation_angle(actual, solution.target)


def _depend_on_each_other(refs: list[ControlRef]) -> bool:
    """Whether any of ``refs`` is among the bones another of them depends on."""
    for name, bones in bones_by_armature(refs).items():
        ob = bpy.data.objects[name]
        for bone in bones:
            if (dependency_bones(ob, [bone]) - {bone}) & set(bones):
                return True
    return bool(object_controls(refs)) and len(refs) > 1


def bake_steps(
    context: bpy.types.Context,
    warp: WarpSolution,
    settings: BakeSettings = BakeSettings(),
    between: BetweenFrames | None = None,
) -> Generator[tuple[int, int], None, BakeReport]:
    """Write the warp into the controls' F-curves in the bake's mode, one control
    at a time: a generator that yields (done, total) after each control, for
    progress and cancelling, and returns the report.

    Controls whose parents follow other controls through constraints are then
    looked at as Blender evaluates them, and corrected from their parents'
    actual motion (again, while a correction can move another corrected
    control's parent, up to ``MAX_PASSES`` times).
    """
    samples = warp.samples
    refs = samples.controls
    before = {ref.label: _key_count(ref) for ref in refs}
    solutions = {s.ref: s for s in warp.controls}
    written = {}
    risky = controls_at_risk(samples)
    # Followers whose parents the source shows moving rigidly with one control:
    # solved now against its warped pose, checked on a few frames after writing.
    check, predicted = predicted_followers(samples, solutions, risky, settings.location_tolerance)
    if check is not None:
        targets = np.stack([solutions[ref].target for ref in predicted], axis=1)
        solutions.update({s.ref: s for s in solve(check, targets)})
    total = len(refs) + len(risky)
    for done, ref in enumerate(refs, 1):
        written.update(write_solutions([solutions[ref]], samples.frames, settings, between))
        yield done, total
    passes = 1
    unpredicted = [ref for ref in risky if ref not in predicted]
    unpredicted += _mispredicted(context, predicted, solutions, samples.frames, settings)
    if unpredicted:
        risky_order = [ref for ref in risky if ref in unpredicted]
        passes = yield from _correct(
            context, risky_order, solutions, written, samples.frames, settings
        )
    return _report(context, warp, solutions, written, before, passes, between)


def _mispredicted(
    context: bpy.types.Context,
    predicted: Sequence[ControlRef],
    solutions: dict,
    frames: np.ndarray,
    settings: BakeSettings,
) -> list[ControlRef]:
    """The predicted followers that miss their targets on a few frames as
    Blender evaluates what was written."""
    if not predicted:
        return []
    sample = check_frames(frames)
    rows = np.searchsorted(frames, sample)
    actual = capture(context, predicted, sample).world_matrices()
    tolerances = (settings.location_tolerance, settings.rotation_tolerance)
    return [
        ref
        for c, ref in enumerate(predicted)
        if missed(solutions[ref], rows, actual[:, c], tolerances)
    ]


def _correct(
    context: bpy.types.Context,
    risky: Sequence[ControlRef],
    solutions: dict,
    written: dict,
    frames: np.ndarray,
    settings: BakeSettings,
):
    """Correction passes for the controls at risk, as Blender evaluates them
    with what was written; updates ``solutions`` and ``written``. Yields like
    ``bake_steps``; returns the number of passes in all (the first write included)."""
    passes = 1
    chained = _depend_on_each_other(risky)
    targets = np.stack([solutions[ref].target for ref in risky], axis=1)
    steps = len(solutions) + len(risky)
    for attempt in range(MAX_PASSES):
        check = capture(context, risky, frames)
        if attempt > 0:
            actual = check.world_matrices()
            errors = [_errors(solutions[ref], actual[:, c]) for c, ref in enumerate(risky)]
            tolerance = settings.location_tolerance, settings.rotation_tolerance
            if all(p.max() <= tolerance[0] and r.max() <= tolerance[1] for p, r in errors):
                break
        corrected = solve(check, targets)
        passes += 1
        for label, fits in write_solutions(corrected, frames, settings).items():
            done_paths = {(f.path, f.index) for f in fits}
            kept = [f for f in written[label] if (f.path, f.index) not in done_paths]
            written[label] = kept + fits
        solutions.update({s.ref: s for s in corrected})
        yield steps, steps
        if not chained:
            break
    return passes


def _written_curves(ref: ControlRef, fits: dict | None) -> dict:
    """(channel, index) -> F-curve of every component a bake wrote."""
    bag = channelbag(ref.object(), create=False)
    found = {}
    for fit in fits:
        fcurve = bag.fcurves.find(ref.data_path_prefix + fit.path, index=fit.index)
        if fcurve is not None:
            found[(fit.path, fit.index)] = fcurve
    return found


def _curve_errors_by_label(samples: SampleSet, solutions: dict, written: dict) -> dict:
    """Label -> (distance, angle) ``curve_errors`` of every control's written
    curves at the sample frames, worked out together (``many_curve_errors``)."""
    controls = []
    for ref in samples.controls:
        fits = written[ref.label]
        unmeasured = [fit for fit in fits if fit.played is None]
        controls.append((solutions[ref], fits, _written_curves(ref, unmeasured)))
    errors = many_curve_errors(controls, samples.frames)
    return {ref.label: e for ref, e in zip(samples.controls, errors, strict=True)}


def _report(
    context: bpy.types.Context,
    warp: WarpSolution,
    solutions: dict,
    written: dict,
    before: dict,
    passes: int,
    between: BetweenFrames | None = None,
) -> BakeReport:
    """The bake's report; ``between`` (BetweenFrames or None) has the warp at
    quarter frames of the controls measured there too."""
    samples = warp.samples
    units = context.scene.unit_settings
    report = BakeReport(
        passes=passes,
        unit_system=units.system,
        scale_length=units.scale_length or 1.0,
        plants=warp.plants,
    )
    # Legs captured only to keep the feet planted are the tool's, not the
    # animator's: reported where they were written, never as limited.
    added = set(warp.plants.added) if warp.plants is not None else set()
    errors = _curve_errors_by_label(samples, solutions, written)
    for c, ref in enumerate(samples.controls):
        solution = solutions[ref]
        label = ref.label
        fits = written[label]
        if label in added and not fits:
            continue
        position, rotation = errors[label]
        measured_between = between is not None and ref in between.solutions and bool(fits)
        if measured_between:
            every = _written_curves(ref, fits)
            at_quarters = curve_errors(
                between.solutions[ref], fits, every, between.frames, use_fitted=False
            )
            position, rotation = max(position, at_quarters[0]), max(rotation, at_quarters[1])
        report.controls.append(
            ControlReport(
                label,
                before[label],
                _key_count(ref),
                float(solution.position_error.max()),
                float(solution.rotation_error.max()),
                written[label],
                [] if label in added else solution.notes,
                position,
                rotation,
                measured_between,
            )
        )
        outside = np.flatnonzero(warp.outside_distance[:, c] > 0)
        if len(outside):
            report.outside_frames[label] = samples.frames[outside].astype(int).tolist()
        folded = np.flatnonzero(warp.folded[:, c])
        if len(folded):
            report.folded_frames[label] = samples.frames[folded].astype(int).tolist()
    return report


def bake_warp(
    context: bpy.types.Context,
    warp: WarpSolution,
    settings: BakeSettings = BakeSettings(),
    progress: Callable[[int, int], None] | None = None,
) -> BakeReport:
    """``bake_steps`` run to the end; ``progress(done, total)`` after each step."""
    return run_steps(bake_steps(context, warp, settings), progress)


def run_steps(steps: Generator, progress: Callable[[int, int], None] | None = None) -> BakeReport:
    """A bake generator run to the end: its report. ``progress(done, total)``
    is called after each step."""
    while True:
        try:
            done, total = next(steps)
        except StopIteration as stop:
            return stop.value
        if progress is not None:
            progress(done, total)
