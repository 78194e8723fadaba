"""Writing a warp into F-curves (the plain every-frame bake) and its report."""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy

import numpy as np

from .actions import channelbag, rewrite_range
from .capture import SampleSet, capture
from .controls import ControlRef, editable_problem
from .warp import ControlSolution, WarpSolution, rotation_path, solve

#: Changes smaller than this (scene units, radians or scale factors) leave a
#: channel component unwritten: the warp does not change it.
UNCHANGED = 1e-6

#: Correction passes for controls whose parents move through constraints.
MAX_PASSES = 3


@dataclass
class ControlReport:
    label: str
    keys_before: int
    keys_after: int
    max_position_error: float
    max_rotation_error: float
    channels_written: list[str]
    notes: list[str]

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class BakeReport:
    """What a bake did, per control, and the warnings of the warp."""

    controls: list[ControlReport] = field(default_factory=list)
    outside_frames: dict[str, list[int]] = field(default_factory=dict)
    folded_frames: dict[str, list[int]] = field(default_factory=dict)
    passes: int = 1

    def summary(self) -> str:
        written = sum(1 for c in self.controls if c.channels_written)
        worst = max((c.max_position_error for c in self.controls), default=0.0)
        text = f"Baked {written} of {len(self.controls)} controls (largest miss {worst:.4g})"
        limited = [c.label for c in self.controls if c.notes]
        if limited:
            text += f"; limited: {', '.join(limited)}"
        if self.outside_frames:
            text += f"; outside the lattice: {', '.join(self.outside_frames)}"
        if self.folded_frames:
            text += f"; lattice folds at: {', '.join(self.folded_frames)}"
        return text

    def as_text(self) -> str:
        lines = [self.summary(), ""]
        for c in self.controls:
            lines.append(
                f"{c.label}: keys {c.keys_before} -> {c.keys_after}, "
                f"position error {c.max_position_error:.3g}, rotation error "
                f"{c.max_rotation_error:.3g} deg"
            )
            lines.extend(f"    {note}" for note in c.notes)
        return "\n".join(lines)


def _owner_and_prefix(ref: ControlRef):
    ob = ref.object()
    if ref.is_bone:
        return ob, f'pose.bones["{bpy.utils.escape_identifier(ref.bone_name)}"].', ref.bone_name
    return ob, "", "Object Transforms"


def transform_fcurves(ref: ControlRef):
    """The F-curves of a control's transform channels in its active action."""
    ob, prefix, _ = _owner_and_prefix(ref)
    bag = channelbag(ob, create=False)
    if bag is None:
        return []
    paths = {prefix + p for p in ("location", "rotation_quaternion", "rotation_euler")}
    paths |= {prefix + p for p in ("rotation_axis_angle", "scale")}
    return [fc for fc in bag.fcurves if fc.data_path in paths]


def _key_count(ref: ControlRef) -> int:
    return sum(len(fc.keyframe_points) for fc in transform_fcurves(ref))


def changed_components(solution: ControlSolution) -> list[tuple[str, int, np.ndarray]]:
    """(channel path, index, values (F,)) of every writable component the warp changes."""
    out = []
    new, old = solution.channels, solution.original
    path = rotation_path(new.rotation_mode)
    for name, attr in (("location", "location"), (path, "rotation"), ("scale", "scale")):
        values, before = getattr(new, attr), getattr(old, attr)
        for i in range(values.shape[1]):
            if not solution.writable[name][i]:
                continue
            if np.abs(values[:, i] - before[:, i]).max() > UNCHANGED:
                out.append((name, i, values[:, i]))
    return out


def check_writable(refs: list[ControlRef]) -> str | None:
    """Why the controls' animation cannot be written, or None."""
    for ob in {ref.object() for ref in refs}:
        problem = editable_problem(ob)
        if problem:
            return problem
    return None


def write_solutions(solutions: list[ControlSolution], frames: np.ndarray) -> dict:
    """Key every frame of the range on the channels the warp changes. Returns
    {label: [channel names written]}."""
    first, last = float(frames[0]), float(frames[-1])
    written = {}
    for solution in solutions:
        ob, prefix, group = _owner_and_prefix(solution.ref)
        components = changed_components(solution)
        written[solution.ref.label] = [f"{name}[{i}]" for name, i, _ in components]
        if not components:
            continue
        bag = channelbag(ob, create=True)
        for name, index, values in components:
            fcurve = bag.fcurves.ensure(prefix + name, index=index, group_name=group)
            rewrite_range(fcurve, frames, values, first, last)
    return written


def _driven_paths(ob) -> set[str]:
    adt = ob.animation_data
    return set() if adt is None else {d.data_path for d in adt.drivers}


def _constraint_targets(owner, con) -> list[tuple]:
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


def _bones_moved_by_constraints(ob, controls: set[str], moved_objects: set[str]) -> set[str]:
    """Bones of armature ``ob`` that move with the warp through a constraint (or
    hang below such a bone): the hierarchy model does not predict them."""
    bones = ob.data.bones
    children = {b.name: [c.name for c in b.children] for b in bones}

    def with_descendants(names):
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
            if pb.name in moved:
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


def needs_verification(samples: SampleSet) -> bool:
    """Whether some control's parent may move through a constraint (or a bone
    parent of an object) in a way the hierarchy alone does not predict, so that
    the bake must look at the evaluated result and correct it."""
    controls_by_armature: dict[str, set[str]] = {}
    for ref in samples.controls:
        if ref.is_bone:
            controls_by_armature.setdefault(ref.object_name, set()).add(ref.bone_name)
    moved_objects = {ref.object_name for ref in samples.controls if not ref.is_bone}
    for name, arm in samples.armatures.items():
        ob = bpy.data.objects[name]
        controls = controls_by_armature.get(name, set())
        unpredicted = _bones_moved_by_constraints(ob, controls, moved_objects)
        if unpredicted & (set(arm.bones) - controls):
            return True
    for ref in samples.controls:
        if ref.is_bone:
            continue
        parent = ref.object().parent
        if parent is None:
            continue
        if parent.name in controls_by_armature and ref.object().parent_type != "OBJECT":
            return True
        if parent.name not in moved_objects and any(
            target.name in moved_objects or target.name in controls_by_armature
            for con in parent.constraints
            for target, _ in _constraint_targets(parent, con)
        ):
            return True
    return False


def _errors(solution: ControlSolution, actual: np.ndarray):
    from .warp import rotation_angle_between

    position = np.linalg.norm(actual[:, :3, 3] - solution.target[:, :3, 3], axis=1)
    return position, rotation_angle_between(actual, solution.target)


def bake_every_frame(
    context, warp: WarpSolution, position_tolerance: float, rotation_tolerance: float
) -> BakeReport:
    """Key every frame of the range on the channels the warp changes, then (where
    parents follow through constraints) look at the evaluated result and correct
    it, up to ``MAX_PASSES`` times. Reports what it did."""
    samples = warp.samples
    refs = samples.controls
    before = {ref.label: _key_count(ref) for ref in refs}
    solutions = warp.controls
    written = write_solutions(solutions, samples.frames)
    report = BakeReport()
    errors = {s.ref.label: (s.position_error, s.rotation_error) for s in solutions}
    if needs_verification(samples):
        for _ in range(MAX_PASSES):
            check = capture(context, refs, samples.frames)
            actual = check.world_matrices()
            errors = {s.ref.label: _errors(s, actual[:, c]) for c, s in enumerate(solutions)}
            off = [
                label
                for label, (p, r) in errors.items()
                if p.max() > position_tolerance or r.max() > rotation_tolerance
            ]
            if not off:
                break
            report.passes += 1
            targets = np.stack([s.target for s in solutions], axis=1)
            corrected = solve(check, targets)
            redo = [s for s in corrected if s.ref.label in off]
            for label, names in write_solutions(redo, samples.frames).items():
                written[label] = sorted(set(written[label]) | set(names))
            solutions = [next((r for r in redo if r.ref == s.ref), s) for s in solutions]
    for c, solution in enumerate(solutions):
        label = solution.ref.label
        position, rotation = errors[label]
        report.controls.append(
            ControlReport(
                label,
                before[label],
                _key_count(solution.ref),
                float(position.max()),
                float(rotation.max()),
                written[label],
                solution.notes,
            )
        )
        outside = np.flatnonzero(warp.outside_distance[:, c] > 0)
        if len(outside):
            report.outside_frames[label] = samples.frames[outside].astype(int).tolist()
        folded = np.flatnonzero(warp.folded[:, c])
        if len(folded):
            report.folded_frames[label] = samples.frames[folded].astype(int).tolist()
    return report
