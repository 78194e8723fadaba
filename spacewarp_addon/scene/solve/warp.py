"""From captured samples and a lattice object to each control's new channels.

For every frame: warp each control's original world matrix (kernel), bring the
new world matrix into the control's own space through its parent (parents first,
each following its parent's warped pose), decompose it into the control's
channels in its own rotation mode with continuity, and keep locked, driven and
connected channels as they were.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from collections.abc import Callable, Collection, Hashable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import bpy

import numpy as np
from bpy_extras.anim_utils import action_get_channelbag_for_slot

from ...kernel import Lattice, warp_matrices
from ...kernel.channels import (
    FLOAT32_EPSILON,
    UNCHANGED_SHARE,
    BoneGroup,
    BoneRest,
    ChainCache,
    ChainTargets,
    Channels,
    Settling,
    basis_to_pose,
    compose_basis,
    decompose_basis,
    decompose_many,
    default_tolerance,
    keep_unwritable,
    rotation_channels,
    rotation_matrices,
    rotation_path,
    shifted_onto,
    solve_chain,
    split_basis,
    with_offsets,
)
from ...kernel.rotation import EULER_ORDERS, affine_inverse, rotation_angle
from ..blender.actions import driven_paths
from ..blender.controls import ControlRef, bone_rests
from ..capture.samples import ArmatureSamples, SampleSet

#: ``tolerance(channel path, index)``: a channel component's value tolerance.
Tolerance = Callable[[str, int], float]


@dataclass(frozen=True)
class ChangeSize:
    """How far a control's new channels move from its captured ones.

    Attributes:
        change: (components,) the largest |new - captured| of each component
            (location, rotation, scale side by side) over the frames.
        value: (components,) the largest |captured| of each, for its float32
            round-off.
    """

    change: np.ndarray
    value: np.ndarray

    @classmethod
    def between(cls, new: Channels, original: Channels) -> ChangeSize:
        """Of channels (F, ...) or (F, n, ...): then each attribute is (n, components)."""
        return cls.of(new, *captured_components(original))

    @classmethod
    def of(cls, new: Channels, captured: np.ndarray, value: np.ndarray) -> ChangeSize:
        """``between`` with the captured side given by ``captured_components``."""
        return cls(np.abs(new.components() - captured).max(axis=0), value)


def captured_components(original: Channels) -> tuple[np.ndarray, np.ndarray]:
    """Components (F, ..., k) of captured channels and their largest magnitudes (..., k)."""
    components = original.components()
    return components, np.abs(components).max(axis=0)


class ChangedComponent(NamedTuple):
    """One channel component the warp changes: its channel path, its index,
    its new values (F,)."""

    channel: str
    index: int
    values: np.ndarray

    @property
    def key(self) -> tuple[str, int]:
        """(channel path, index), as the bake's F-curve tables key it."""
        return (self.channel, self.index)


@dataclass
class ControlSolution:
    """The warped channels of one control over F frames.

    Attributes:
        channels: the channels to key (locked, driven and connected channels
            keep their original values).
        original: the captured channels.
        writable: channel path -> (width,) bool, which components may be keyed.
        target: (F, 4, 4) the warped world matrices.
        achieved: (F, 4, 4) the world matrices the channels give; None for a
            bone solved for its channels only (``Solver.solve(achieved=False)``).
        notes: why a control cannot reach its target (locks, constraints, ...).
        change_size: how far ``channels`` move from ``original``, measured by
            the solve (None: measured when asked). Solutions are values: a
            change makes a new one, never edits ``channels`` in place.
    """

    ref: ControlRef
    channels: Channels
    original: Channels
    writable: dict[str, np.ndarray]
    target: np.ndarray
    achieved: np.ndarray | None
    notes: list[str] = field(default_factory=list)
    change_size: ChangeSize | None = None

    @property
    def position_error(self) -> np.ndarray:
        """(F,) world distance between achieved and target positions."""
        return np.linalg.norm(self.achieved[:, :3, 3] - self.target[:, :3, 3], axis=1)

    @property
    def rotation_error(self) -> np.ndarray:
        """(F,) degrees between achieved and target orientations."""
        return rotation_angle(self.achieved, self.target)

    def changed_components(
        self, tolerance: Tolerance = default_tolerance
    ) -> list[ChangedComponent]:
        """Every writable component the warp changes, channel by channel
        (location, rotation, scale).

        A change counts when it exceeds ``UNCHANGED_SHARE`` of the component's
        tolerance (``tolerance(channel, index)``, the bake's) and the float32
        round-off of its captured values: an undeformed lattice writes nothing."""
        names = tuple(self.channels.component_names())
        moved = changed_masks([self], tolerance)[0]
        values = self.channels.components()
        return [ChangedComponent(*names[k], values[:, k]) for k in np.flatnonzero(moved)]


def changed_masks(
    solutions: list[ControlSolution], tolerance: Tolerance = default_tolerance
) -> list[np.ndarray]:
    """Per solution, (components,) bool: which writable components the warp
    changes (see ``ControlSolution.changed_components``), compared for all
    solutions of one rotation mode at once."""
    out: list = [None] * len(solutions)
    modes: dict = {}
    for i, s in enumerate(solutions):
        modes.setdefault(s.channels.rotation_mode, []).append(i)
    for members in modes.values():
        chosen = [solutions[i] for i in members]
        path = chosen[0].channels.rotation_path
        sizes = [s.change_size or ChangeSize.between(s.channels, s.original) for s in chosen]
        names = tuple(chosen[0].channels.component_names())
        noise = 4.0 * FLOAT32_EPSILON * np.array([size.value for size in sizes])
        thresholds = np.maximum(_tolerance_shares(names, tolerance), noise)
        moved = np.array([size.change for size in sizes]) > thresholds  # (n, k)
        writable = np.array([
            np.concatenate([s.writable[p] for p in ("location", path, "scale")]) for s in chosen
        ])  # fmt: skip
        for i, row in zip(members, moved & writable, strict=True):
            out[i] = row
    return out


@functools.lru_cache(maxsize=256)
def _tolerance_shares(names: tuple, tolerance: Tolerance) -> np.ndarray:
    """(components,) ``UNCHANGED_SHARE`` of each named component's tolerance."""
    return UNCHANGED_SHARE * np.array([tolerance(name, index) for name, index in names])


@dataclass
class WarpSolution:
    """Everything a bake writes, and what the report says."""

    samples: SampleSet
    controls: list[ControlSolution]
    folded: np.ndarray  # (F, C)
    outside_distance: np.ndarray  # (F, C)
    diagonal: float
    plants: object = None  # PlantReport of keeping the feet planted, or None
    #: Largest move of a lattice point from its rest place, over the frames, as
    #: a fraction of the lattice's diagonal (0: the warp is the identity).
    largest_point_move: float = float("nan")


#: Axis whose deformed direction orthogonalization keeps, per ``orthogonalize``
#: setting (None: the nearest rotation).
KEEP_AXIS = {"POLAR": None, "KEEP_X": 0, "KEEP_Y": 1, "KEEP_Z": 2}


def warp_targets(
    lattices: list[Lattice], world: np.ndarray, keep_axis: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Warped world matrices (F, C, 4, 4), fold mask and outside distance (F, C)."""
    f, c = world.shape[:2]
    if len(lattices) == 1:
        result = warp_matrices(lattices[0], world.reshape(-1, 4, 4), keep_axis)
        return (
            result.matrices.reshape(f, c, 4, 4),
            result.folded.reshape(f, c),
            result.outside_distance.reshape(f, c),
        )
    out = np.empty_like(world)
    folded = np.empty((f, c), dtype=bool)
    outside = np.empty((f, c))
    for i, lattice in enumerate(lattices):
        result = warp_matrices(lattice, world[i], keep_axis)
        out[i], folded[i], outside[i] = result.matrices, result.folded, result.outside_distance
    return out, folded, outside


def _captured_channels(values: dict[str, np.ndarray], rotation_mode: str) -> Channels:
    return Channels(
        values["location"].copy(),
        values[rotation_path(rotation_mode)].copy(),
        values["scale"].copy(),
        rotation_mode,
    )


def _locks(
    owner: bpy.types.PoseBone | bpy.types.Object,
    rotation_mode: str,
    connected: bool,
    driven: set,
    prefix: str,
):
    """Writable components per channel path: False where locked, driven or connected."""
    location = ~np.array(owner.lock_location, dtype=bool)
    if connected:
        location[:] = False
    rotation_lock = np.array(owner.lock_rotation, dtype=bool)
    path = rotation_path(rotation_mode)
    if path == "rotation_euler":
        rotation = ~rotation_lock
    else:
        w_locked = owner.lock_rotation_w if owner.lock_rotations_4d else False
        rotation = ~np.concatenate([[w_locked], rotation_lock])
    scale = ~np.array(owner.lock_scale, dtype=bool)
    writable = {"location": location, path: rotation, "scale": scale}
    for name, mask in writable.items():
        for i in range(len(mask)):
            if (prefix + name, i) in driven:
                mask[i] = False
    return writable


def locked_fcurve_paths(ob: bpy.types.Object) -> set[tuple[str, int]]:
    """(data_path, index) of the F-curves of ``ob``'s active action and slot that
    are locked in the Graph Editor (``FCurve.lock``): never written, like locked
    transform channels."""
    adt = ob.animation_data
    bag = action_get_channelbag_for_slot(adt.action, adt.action_slot) if adt else None
    if bag is None:
        return set()
    return {(fc.data_path, fc.array_index) for fc in bag.fcurves if fc.lock}


def _locked_note(locked: Collection[str], prefix: str, paths: Sequence[str]) -> list[str]:
    """The note naming the locked F-curves of a control's channels ``paths``
    (data paths after ``prefix``), or none."""
    names = sorted(
        f"{p[len(prefix) :]}[{i}]"
        for p, i in locked
        if p.startswith(prefix) and p[len(prefix) :] in paths
    )
    if not names:
        return []
    return [f"F-curves locked in the Graph Editor are not written: {', '.join(names)}"]


def _notes(
    writable: dict, owner: bpy.types.PoseBone | bpy.types.Object, connected: bool, driven_any: bool
) -> list[str]:
    notes = []
    if connected:
        notes.append("connected bone: location cannot change")
    names = {"location": "location", "scale": "scale"}
    for path, mask in writable.items():
        if not mask.all() and not (connected and path == "location"):
            notes.append(f"{names.get(path, 'rotation')} partly locked or driven")
    if any(c.enabled and c.influence > 0 for c in owner.constraints):
        notes.append("has constraints: its channels do not fully decide where it goes")
    if driven_any:
        notes.append("driven channels are not written")
    return notes


@dataclass(frozen=True)
class ControlChannels:
    """What the solver keeps of one control from its capture.

    Attributes:
        ref: the control. rotation_mode: its rotation mode.
        original: its captured channels (F, width).
        writable: channel path -> (width,) bool, which components may be keyed.
        notes: why it may not reach its target.
        free: whether every component may be written.
    """

    ref: ControlRef
    rotation_mode: str
    original: Channels
    writable: dict
    notes: tuple[str, ...]
    free: bool


def _bone_control(
    ob: bpy.types.Object,
    arm: ArmatureSamples,
    ref: ControlRef,
    driven: set,
    locked: Collection[str] = frozenset(),
) -> ControlChannels:
    b = arm.bones.index(ref.bone_name)
    pb = ob.pose.bones[ref.bone_name]
    original = _captured_channels({k: v[:, b] for k, v in arm.channels.items()}, pb.rotation_mode)
    prefix = ref.data_path_prefix
    connected = pb.bone.use_connect and pb.bone.parent is not None
    writable = _locks(pb, pb.rotation_mode, connected, driven | locked, prefix)
    driven_any = any(p.startswith(prefix) for p, _ in driven)
    notes = _notes(writable, pb, connected, driven_any)
    notes = tuple(notes + _locked_note(locked, prefix, writable))
    free = all(mask.all() for mask in writable.values())
    return ControlChannels(ref, pb.rotation_mode, original, writable, notes, free)


@dataclass
class _ArmaturePlan:
    """One armature's part of a solve, prepared once per sample set.

    Attributes:
        samples: its captured motion. rests: its captured bones' rest data.
        controls: bone index (into ``samples.bones``) -> its control.
        base: bone index -> the captured pose through the same conversion.
        inverse_world: (F, 4, 4) inverse of the armature object's world matrices.
    """

    samples: ArmatureSamples
    rests: list[BoneRest]
    controls: dict[int, ControlChannels]
    base: dict[int, Channels]
    inverse_world: np.ndarray

    @functools.cached_property
    def bones(self) -> list[int]:
        """The controls' bone indices."""
        return list(self.controls)

    @functools.cached_property
    def after(self) -> list[int]:
        """Controls converted to channels after the chain (all but ``settle_in_chain``)."""
        return [b for b in self.controls if b not in self.settle_in_chain]

    @functools.cached_property
    def locked_after(self) -> np.ndarray:
        """(len(after),) which of them may not write every channel: their poses
        follow from their settled channels."""
        return np.array([not self.controls[b].free for b in self.after], dtype=bool)

    @functools.cached_property
    def locked_group(self) -> BoneGroup:
        """The ``locked_after`` bones, for their parent transforms."""
        chosen = [b for b, k in zip(self.after, self.locked_after, strict=True) if k]
        return BoneGroup.of(self.rests, chosen)

    @functools.cached_property
    def posed(self) -> frozenset:
        """Bones whose new poses give the controls' achieved matrices: the
        controls, and the parents of those posed after the chain."""
        parents = self.locked_group.parents
        return frozenset(self.bones) | frozenset(int(p) for p in parents[parents >= 0])

    @functools.cached_property
    def settle_in_chain(self) -> frozenset:
        """Controls with channels they may not write that other captured bones
        hang below: their settled pose must be known before their children's."""
        parents = {rest.parent for rest in self.rests}
        return frozenset(b for b, c in self.controls.items() if not c.free and b in parents)


def _armature_plan(samples: SampleSet, arm: ArmatureSamples) -> _ArmaturePlan:
    ob = bpy.data.objects[arm.name]
    rests = with_offsets(bone_rests(ob, arm.bones))
    driven = driven_paths(ob)
    locked = locked_fcurve_paths(ob)
    controls = {
        arm.bones.index(ref.bone_name): _bone_control(ob, arm, ref, driven, locked)
        for ref in samples.controls
        if ref.is_bone and ref.object_name == arm.name
    }
    # Baseline: the captured poses through the same conversion.
    targets = ChainTargets.of({b: arm.pose[:, b] for b in controls})
    _, base_basis = solve_chain(rests, arm.pose, targets, poses_of=frozenset())
    base = {}
    for mode in {c.rotation_mode for c in controls.values()}:
        bones = [b for b, c in controls.items() if c.rotation_mode == mode]
        reference = np.array([controls[b].original.rotation[0] for b in bones])
        many = decompose_many(base_basis[:, bones], mode, reference)
        base.update({b: many[:, j] for j, b in enumerate(bones)})
    return _ArmaturePlan(arm, rests, controls, base, affine_inverse(arm.world))


class _ModeGroup(NamedTuple):
    """The controls of one rotation mode among a list of bones.

    Attributes:
        mode: their rotation mode. columns: (k,) their places in the list.
        bones: (k,) their bone indices.
    """

    mode: str
    columns: np.ndarray
    bones: tuple


@dataclass(frozen=True)
class _Stacked:
    """A group of controls of one rotation mode side by side, from the capture.

    Attributes:
        original, base: captured channels and baselines (F, n, width).
        masks: channel path -> (n, width) bool, which components may be keyed.
        free: whether every component of every one may be keyed.
    """

    original: Channels
    base: Channels
    masks: dict[str, np.ndarray]
    free: bool


@dataclass(frozen=True)
class _StackedAtFrames:
    """A ``_Stacked`` group at the frames of a solve: captured channels,
    their components and largest magnitudes (``captured_components``), baselines."""

    original: Channels
    captured: tuple[np.ndarray, np.ndarray]
    base: Channels


class _Record(NamedTuple):
    """One control of an armature plan at the frames of a solve: its bone, its
    column in the targets, its ``ControlChannels`` and captured channels there."""

    bone: int
    column: int
    control: ControlChannels
    original: Channels


class _Settled(NamedTuple):
    """A control's channels (F, width) to key, and how far they move."""

    channels: Channels
    change_size: ChangeSize


@dataclass
class _AtFrames:
    """What a ``Solver`` keeps of its solves at one set of frames.

    Attributes:
        chains: armature name -> its chain solve's cache at these frames.
        groups: (armature name, bones) -> the group at these frames.
        records: armature name -> its plan's controls at these frames.
    """

    chains: dict[str, ChainCache] = field(default_factory=dict)
    groups: dict[tuple, _StackedAtFrames] = field(default_factory=dict)
    records: dict[str, list[_Record]] = field(default_factory=dict)


#: Sets of frames whose solves a ``Solver`` keeps what it prepared for: a live
#: preview alternates between the frame being edited and the whole range, and
#: steps from frame to frame.
FRAMES_KEPT = 4


class _SolverCache:
    """What a ``Solver`` keeps between solves, one per solver.

    Keys and eviction:
        stacked, modes: by (armature name, bones tuple), the groups of controls
            as the capture gives them and their split by rotation mode. They
            depend on the capture only and are kept for the solver's life (a
            plan's batches make a fixed, small set of groups).
        ``at(frames_key)``: by frames key (``"all"`` or the tuple of frame
            indices), what depends on the frames too (``_AtFrames``). The
            ``frames_kept`` keys used last are kept; using another drops the
            one used longest ago.
    """

    def __init__(self, frames_kept: int = FRAMES_KEPT):
        if frames_kept < 1:
            raise ValueError("a solver cache keeps at least one set of frames")
        self.stacked: dict[tuple, _Stacked] = {}
        self.modes: dict[tuple, list[_ModeGroup]] = {}
        self._frames: OrderedDict[object, _AtFrames] = OrderedDict()
        self._frames_kept = frames_kept

    def at(self, frames_key: Hashable) -> _AtFrames:
        """What is kept for the solves at ``frames_key``, made on first use."""
        entry = self._frames.get(frames_key)
        if entry is not None:
            self._frames.move_to_end(frames_key)
            return entry
        entry = self._frames[frames_key] = _AtFrames()
        while len(self._frames) > self._frames_kept:
            self._frames.popitem(last=False)
        return entry

    @property
    def frames_keys(self) -> list:
        """The frames keys kept, the one used longest ago first."""
        return list(self._frames)


class _ConvertedPart(NamedTuple):
    """One rotation mode's share of a ``_Converted``: its controls, their
    channels (F, k, width) to key and how far they move (each attribute (k, components))."""

    group: _ModeGroup
    channels: Channels
    change_size: ChangeSize


@dataclass(frozen=True)
class _Converted:
    """Channels of n bones from their wanted bases (F, n, 4, 4), by rotation mode."""

    parts: list[_ConvertedPart]
    shape: tuple
    dtype: np.dtype

    def by_bone(self) -> dict[int, _Settled]:
        """Bone index -> its channels and change size."""
        out = {}
        for part in self.parts:
            size = part.change_size
            for j, b in enumerate(part.group.bones):
                out[b] = _Settled(part.channels[:, j], ChangeSize(size.change[j], size.value[j]))
        return out

    def bases(self, composed: np.ndarray | None = None) -> np.ndarray:
        """The bases (F, n, 4, 4) the channels give (locked components kept),
        of the bones where ``composed`` (n,) is True (default all; the others unset)."""
        result = np.empty(self.shape, dtype=self.dtype)
        for part in self.parts:
            cols = part.group.columns
            needed = None if composed is None else composed[cols]
            if needed is None or needed.all():
                result[:, cols] = compose_basis(part.channels)
            elif needed.any():
                result[:, cols[needed]] = compose_basis(part.channels[:, needed])
        return result


class _Rows(NamedTuple):
    """The sample frames a solve works at: ``index`` into (F, ...) arrays (a
    slice for all of them) and ``key``, what the solver's cache keeps them by
    ("all" or the tuple of indices)."""

    index: np.ndarray | slice
    key: str | tuple

    @classmethod
    def of(cls, frames: Sequence[int] | None) -> _Rows:
        if frames is None:
            return cls(slice(None), "all")
        index = np.asarray(frames)
        return cls(index, tuple(index.tolist()))


class Solver:
    """Turns target world matrices of a sample set's controls into channels.

    Everything that depends only on the captured motion (rest data, locks, the
    baseline conversion of the captured poses) is prepared once, so solving for
    new targets (a lattice edit, one frame of a live preview) costs only the
    chain through the warped poses, solved a hierarchy level at a time for all
    controls of a level at once. What it keeps between solves is in one
    ``_SolverCache``.
    """

    def __init__(self, samples: SampleSet):
        self.samples = samples
        self.column = {ref: c for c, ref in enumerate(samples.controls)}
        self.armatures = {
            name: _armature_plan(samples, arm) for name, arm in samples.armatures.items()
        }
        self._columns = {
            name: [self.column[plan.controls[b].ref] for b in plan.bones]
            for name, plan in self.armatures.items()
        }
        self._cache = _SolverCache()

    def _stacked(self, plan: _ArmaturePlan, bones: tuple) -> _Stacked:
        """A group of controls of one rotation mode side by side, built once per group."""
        key = (plan.samples.name, bones)
        cached = self._cache.stacked.get(key)
        if cached is None:
            controls = [plan.controls[b] for b in bones]
            masks = {
                path: np.stack([c.writable[path] for c in controls])
                for path in controls[0].writable
            }
            cached = self._cache.stacked[key] = _Stacked(
                Channels.stack([c.original for c in controls]),
                Channels.stack([plan.base[b] for b in bones]),
                masks,
                all(c.free for c in controls),
            )
        return cached

    def _stacked_at(self, plan: _ArmaturePlan, bones: tuple, rows: _Rows):
        """``_stacked`` at ``rows``, kept while solves at those rows are kept."""
        at = self._cache.at(rows.key)
        key = (plan.samples.name, bones)
        cached = at.groups.get(key)
        if cached is None:
            stacked = self._stacked(plan, bones)
            original = stacked.original[rows.index]
            cached = at.groups[key] = _StackedAtFrames(
                original, captured_components(original), stacked.base[rows.index]
            )
        return cached

    def _modes(self, plan: _ArmaturePlan, bones: tuple) -> list[_ModeGroup]:
        """The rotation mode groups of ``bones``, once per tuple."""
        key = (plan.samples.name, bones)
        cached = self._cache.modes.get(key)
        if cached is None:
            by_mode: dict = {}
            for j, b in enumerate(bones):
                by_mode.setdefault(plan.controls[b].rotation_mode, []).append(j)
            cached = self._cache.modes[key] = [
                _ModeGroup(mode, np.array(cols), tuple(bones[j] for j in cols))
                for mode, cols in by_mode.items()
            ]
        return cached

    def _convert(
        self,
        plan: _ArmaturePlan,
        bones: Sequence[str],
        wanted: np.ndarray,
        rows: _Rows,
    ) -> _Converted:
        """Channels of ``bones`` (n,) from their wanted bases (F, n, 4, 4), the
        captured ones moved by the change and locked components kept."""
        location, rotation, scale = split_basis(wanted)
        parts = []
        for group in self._modes(plan, tuple(bones)):
            mode, cols = group.mode, group.columns
            whole = self._stacked(plan, group.bones)
            stacked = self._stacked_at(plan, group.bones, rows)
            original = stacked.original
            # Euler: each frame on the animator's own branch first.
            reference = original.rotation if mode in EULER_ORDERS else original.rotation[0]
            values = rotation_channels(rotation[:, cols], mode, reference)
            new = Channels(location[:, cols], values, scale[:, cols], mode)
            final = shifted_onto(original, new, stacked.base)
            if not whole.free:
                final = keep_unwritable(final, original, whole.masks)
            # What the warp changes, measured here on the stacked group.
            parts.append(_ConvertedPart(group, final, ChangeSize.of(final, *stacked.captured)))
        return _Converted(parts, wanted.shape, wanted.dtype)

    def _settle(
        self,
        plan: _ArmaturePlan,
        rows: _Rows,
        settled: dict,
    ):
        """The chain's ``settle``: only bones whose locked channels change their
        pose *and* that others hang below are settled within the chain (their
        children follow the settled pose); all others are converted at once
        after it. Their channels go into ``settled`` (bone -> ``_Settled``)."""

        def settle(indices: Sequence, wanted: np.ndarray):
            limited = [j for j, b in enumerate(indices) if b in plan.settle_in_chain]
            if not limited:
                return wanted
            result = wanted.copy()
            chosen = [indices[j] for j in limited]
            converted = self._convert(plan, chosen, wanted[:, limited], rows)
            result[:, limited] = converted.bases()
            settled.update(converted.by_bone())
            return result

        return settle

    def _chain(
        self,
        plan: _ArmaturePlan,
        targets: np.ndarray,
        rows: _Rows,
        achieved: bool,
        settled: dict,
    ):
        """New poses and wanted bases (F, B, 4, 4) of the plan's bones through
        the chain, for the controls' targets (F, C, 4, 4)."""
        arm = plan.samples
        local = plan.inverse_world[rows.index][:, None] @ targets[:, self._columns[arm.name]]
        chains = self._cache.at(rows.key).chains
        if arm.name not in chains:
            chains[arm.name] = ChainCache()
        return solve_chain(
            plan.rests,
            arm.pose[rows.index],
            ChainTargets.stacked(plan.bones, local),
            Settling(self._settle(plan, rows, settled), plan.settle_in_chain),
            chains[arm.name],
            poses_of=plan.posed if achieved else frozenset(),
        )

    def _solve_armature(
        self,
        plan: _ArmaturePlan,
        targets: np.ndarray,
        rows: _Rows,
        achieved: bool,
    ) -> dict:
        settled: dict[int, _Settled] = {}
        new_pose, wanted = self._chain(plan, targets, rows, achieved, settled)
        after = plan.after
        if after:
            converted = self._convert(plan, after, wanted[:, after], rows)
            settled.update(converted.by_bone())
            # Only where the poses are asked for do locked bones need their bases:
            # their poses from their settled bases.
            if achieved and plan.locked_after.any():
                bases = converted.bases(plan.locked_after)
                transform = plan.locked_group.transforms(new_pose, new_pose.shape[0])
                new_pose[:, list(plan.locked_group.members)] = basis_to_pose(
                    transform, bases[:, plan.locked_after]
                )
        arm = plan.samples
        posed_world = arm.world[rows.index][:, None] @ new_pose[:, plan.bones] if achieved else None
        out = {}
        for j, record in enumerate(self._records(plan, rows)):
            control = record.control
            channels, change_size = settled[record.bone]
            out[control.ref] = ControlSolution(
                control.ref,
                channels,
                record.original,
                control.writable,
                targets[:, record.column],
                None if posed_world is None else posed_world[:, j],
                list(control.notes),
                change_size,
            )
        return out

    def _records(self, plan: _ArmaturePlan, rows: _Rows) -> list[_Record]:
        """The plan's controls at ``rows``, kept while solves at those rows are kept."""
        records = self._cache.at(rows.key).records
        name = plan.samples.name
        if name not in records:
            records[name] = [
                _Record(b, c, plan.controls[b], plan.controls[b].original[rows.index])
                for b, c in zip(plan.bones, self._columns[name], strict=True)
            ]
        return records[name]

    def solve(
        self, targets: np.ndarray, frames: Sequence[int] | None = None, achieved: bool = True
    ) -> list[ControlSolution]:
        """Channels for targets (F', C, 4, 4) at ``frames`` (indices into the sample
        frames, default all of them); with ``achieved`` False the bones' achieved
        world matrices are left out (a live preview sets the channels and
        Blender shows where they go)."""
        rows = _Rows.of(frames)
        solutions: dict[ControlRef, ControlSolution] = {}
        for plan in self.armatures.values():
            solutions.update(self._solve_armature(plan, targets, rows, achieved))
        for ref in self.samples.controls:
            if ref not in solutions:  # objects, after the bones they may hang from
                solutions[ref] = _solve_object(
                    ref, self.samples, targets, self.column, solutions, rows.index
                )
        return [solutions[ref] for ref in self.samples.controls]


def solve(samples: SampleSet, targets: np.ndarray) -> list[ControlSolution]:
    """Channels that bring every control to its target world matrix (F, C, 4, 4).

    The channels are the captured ones moved by the change the targets make:
    the conversion of the captured motion itself is the baseline.
    """
    return Solver(samples).solve(targets)


def _object_delta(ob: bpy.types.Object):
    """(delta rotation (3, 3), delta location (3,), delta scale (3,)) of an object."""
    mode = ob.rotation_mode
    if mode == "QUATERNION":
        rotation = rotation_matrices(np.array([ob.delta_rotation_quaternion]), "QUATERNION")[0]
    elif mode == "AXIS_ANGLE":
        rotation = np.eye(3)  # Blender exposes no delta axis-angle
    else:
        rotation = rotation_matrices(np.array([ob.delta_rotation_euler]), mode)[0]
    return rotation, np.array(ob.delta_location), np.array(ob.delta_scale)


def _strip_deltas(basis: np.ndarray, d_rot: np.ndarray, d_loc: np.ndarray, d_scale: np.ndarray):
    """matrix_basis = T(loc + dloc) @ D @ R @ S(scale * dscale): the part of the
    channels alone, T(loc) @ R @ S(scale)."""
    plain = basis.copy()
    plain[:, :3, :3] = d_rot.T @ basis[:, :3, :3] / d_scale[None, None, :]
    plain[:, :3, 3] -= d_loc
    return plain


def _solve_object(
    ref: ControlRef,
    samples: SampleSet,
    targets: np.ndarray,
    column: int,
    solved: dict,
    frames: np.ndarray | slice = slice(None),
) -> ControlSolution:
    ob = bpy.data.objects[ref.object_name]
    full = samples.objects[ref.object_name]
    data = type(full)(
        full.name,
        full.world[frames],
        full.basis[frames],
        {k: v[frames] for k, v in full.channels.items()},
    )
    # world = parent world @ matrix_parent_inverse @ basis: all but the basis.
    parent_space = data.world @ affine_inverse(data.basis)
    parent_ref = ControlRef(ob.parent.name) if ob.parent is not None else None
    if parent_ref in solved and ob.parent_type == "OBJECT":
        # The parent is warped too: the parent space moves with it.
        parent_world = samples.objects[ob.parent.name].world[frames]
        moved = solved[parent_ref].achieved @ affine_inverse(parent_world)
        parent_space = moved @ parent_space
    target = targets[:, column[ref]]
    d_rot, d_loc, d_scale = _object_delta(ob)
    wanted_basis = _strip_deltas(affine_inverse(parent_space) @ target, d_rot, d_loc, d_scale)
    base_basis = _strip_deltas(data.basis, d_rot, d_loc, d_scale)
    original = _captured_channels(data.channels, ob.rotation_mode)
    driven = driven_paths(ob)
    locked = locked_fcurve_paths(ob)
    writable = _locks(ob, ob.rotation_mode, False, driven | locked, "")
    start = original.rotation[0]
    wanted = decompose_basis(wanted_basis, ob.rotation_mode, start)
    base = decompose_basis(base_basis, ob.rotation_mode, start)
    settled = keep_unwritable(shifted_onto(original, wanted, base), original, writable)
    basis = compose_basis(settled)
    basis[:, :3, :3] = d_rot @ basis[:, :3, :3] * d_scale[None, None, :]
    basis[:, :3, 3] += d_loc
    transform_paths = {"location", rotation_path(ob.rotation_mode), "scale"}
    driven_any = any(p in transform_paths for p, _ in driven)
    notes = _notes(writable, ob, False, driven_any) + _locked_note(locked, "", writable)
    return ControlSolution(ref, settled, original, writable, target, parent_space @ basis, notes)
