"""Feet kept planted through a warp.

At capture, the legs of every warped character are found (``legs``) and their
bones captured with the controls; the source motion gives each foot's
contacts (heel and toe of FK feet, the control of IK feet), stored on the
lattice where the animator can edit them. After the warp, before the channel
solve: IK foot controls are held still during their contacts; FK legs get
their feet's own warped targets, held the same way, and each leg is solved by
two-bone IK from the warped root, which is lowered the least (smoothly) where
a foot is out of reach. With plants off, the legs only follow the root.

Spaces: world. Shapes: targets (F, C, 4, 4) in the sample set's control order.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field

import bpy

import numpy as np

from ...kernel import Lattice
from ...kernel.contacts import (
    BLEND_FRAMES,
    ContactThresholds,
    blended,
    default_thresholds,
    find_contacts,
    frozen_warp,
    holding,
    merged,
    standing_parts,
)
from ...kernel.limb_ik import PlantedLeg, SourceLeg, root_lowering, solve_leg
from ...kernel.rotation import affine_inverse
from ..blender.controls import ControlRef, bones_by_armature, ordered, split_object_name
from ..blender.lists import remove_item
from ..capture.samples import SampleSet
from .legs import (
    IKFoot,
    Leg,
    character_height,
    control_above,
    find_ik_feet,
    find_legs,
    why_no_legs,
)

PLANTS_KEY = "_spacewarp_plants"
UP = np.array([0.0, 0.0, 1.0])
#: Frames over which a root lowering eases in and out (each side, twice this).
LOWERING_RADIUS = 6
#: The root is never lowered by more than this share of the character's
#: height: beyond, the warp asks for a stride no leg makes, and it is reported.
MAX_LOWERING = 0.1
#: A human leg (hip to ankle) is about this share of the body's height.
LEG_SHARE = 0.5


@dataclass(frozen=True)
class Contact:
    """A foot (its label) on the ground from ``start`` to ``end`` (scene frames,
    inclusive): an FK foot's heel or toe, an IK foot's control."""

    foot: str
    start: int
    end: int


@dataclass
class PlantSetup:
    """The feet of the warped characters.

    Attributes:
        legs: FK legs (their bones are among the captured controls).
        ik_feet: IK foot controls.
        added: labels of the controls captured only for the legs.
        heights: armature name -> character height (world units).
        missing: armature name -> why no foot of it was found.
        leg_lengths: foot label -> its leg's length, hip to ankle (world units).
        fps: the scene's frames per second at capture.
    """

    legs: list[Leg] = field(default_factory=list)
    ik_feet: list[IKFoot] = field(default_factory=list)
    added: list[str] = field(default_factory=list)
    heights: dict[str, float] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)
    leg_lengths: dict[str, float] = field(default_factory=dict)
    fps: float = 24.0

    def to_json(self) -> str:
        return json.dumps(
            {
                "legs": [leg.as_dict() for leg in self.legs],
                "ik_feet": [foot.as_dict() for foot in self.ik_feet],
                "added": self.added,
                "heights": self.heights,
                "missing": self.missing,
                "leg_lengths": self.leg_lengths,
                "fps": self.fps,
            }
        )

    @classmethod
    def from_json(cls, text: str) -> PlantSetup:
        data = json.loads(text)
        legs = [Leg(**{**d, "toe_offset": tuple(d["toe_offset"])}) for d in data["legs"]]
        return cls(
            legs,
            [IKFoot(**d) for d in data["ik_feet"]],
            list(data["added"]),
            dict(data["heights"]),
            dict(data.get("missing", {})),
            dict(data.get("leg_lengths", {})),
            float(data.get("fps", 24.0)),
        )

    def leg_length(self, foot: str, armature: str) -> float:
        """The leg's length of a foot (world units); for a setup stored before
        they were, the share of the character's height a human leg is."""
        return self.leg_lengths.get(foot, LEG_SHARE * self.heights.get(armature, 0.0))

    def thresholds(self, foot: str, armature: str, fps: float | None = None) -> ContactThresholds:
        """Contact thresholds of a foot at ``fps`` (default the setup's)."""
        return default_thresholds(self.leg_length(foot, armature), fps or self.fps)

    @property
    def feet(self) -> list[str]:
        return [leg.label for leg in self.legs] + [foot.label for foot in self.ik_feet]

    def feet_by_armature(self) -> dict[str, list[str]]:
        """Armature name -> its foot bones (FK) and foot controls (IK)."""
        out: dict[str, list[str]] = {}
        for leg in self.legs:
            out.setdefault(leg.armature, []).append(leg.foot)
        for foot in self.ik_feet:
            out.setdefault(foot.armature, []).append(foot.control)
        return out


def parse_feet(text: str) -> dict[str, str]:
    """Foot patterns from ``ARMATURE:BONE_GLOB`` or ``BONE_GLOB`` (every
    armature) entries separated by ``;``: armature name ("" for all) -> globs."""
    out: dict[str, list[str]] = {}
    for entry in (e.strip() for e in text.split(";")):
        if not entry:
            continue
        name, glob = split_object_name(entry)
        ob = bpy.data.objects.get(name)
        if ob is None or ob.type != "ARMATURE" or not glob:
            name, glob = "", entry
        out.setdefault(name, []).append(glob)
    return {name: ";".join(globs) for name, globs in out.items()}


def plant_setup(refs: list[ControlRef], feet: dict[str, str] | None = None) -> PlantSetup:
    """The feet of the armatures among ``refs``; ``feet`` maps an armature name
    (or "" for all) to ``;``-separated globs of its foot bones (else found)."""
    feet = feet or {}
    setup = PlantSetup(fps=scene_fps(bpy.context.scene))
    for name, bones in bones_by_armature(refs).items():
        ob = bpy.data.objects[name]
        controls = set(bones)
        scale = float(np.abs(np.array(ob.matrix_world.to_scale())).max())
        for ik in find_ik_feet(ob, controls):
            setup.ik_feet.append(ik)
            setup.leg_lengths[ik.label] = ik.chain_length * scale
        patterns = feet.get(name, feet.get("", ""))
        legs = find_legs(ob, patterns)
        for leg in legs:
            root = control_above(ob.data.bones[leg.thigh], controls)
            if not root and leg.foot not in controls:
                continue  # nothing warped moves it
            setup.legs.append(dataclasses.replace(leg, root=root))
            length = sum(ob.data.bones[b].length for b in (leg.thigh, leg.shin))
            setup.leg_lengths[leg.label] = length * scale
            for bone in (leg.thigh, leg.shin, leg.foot):
                if bone not in controls:
                    setup.added.append(ControlRef(name, bone).label)
        if any(f.armature == name for f in (*setup.legs, *setup.ik_feet)):
            setup.heights[name] = character_height(ob)
        else:
            setup.missing[name] = (
                "its legs hang from no warped control"
                if legs
                else f"no free leg above a bone matching '{patterns}'"
                if patterns
                else why_no_legs(ob)
            )
    return setup


def with_leg_controls(refs: list[ControlRef], setup: PlantSetup) -> list[ControlRef]:
    """The controls and the bones of the setup's legs, parents first."""
    return ordered([*refs, *(ControlRef.parse(label) for label in setup.added)])


def _frame_contacts(runs: np.ndarray, frames: np.ndarray, foot: str) -> list[Contact]:
    return [Contact(foot, int(frames[a]), int(frames[b])) for a, b in runs]


def _part_runs(samples: SampleSet, setup: PlantSetup, fps: float):
    """Per foot: (label, {part: (K, 2) frame-index contacts}): an FK foot's
    heel (its head) and toe (its tail), an IK foot's control."""
    world = samples.world_matrices()
    column = {ref.label: c for c, ref in enumerate(samples.controls)}
    for leg in setup.legs:
        thresholds = default_thresholds(_leg_length(world, column, leg), fps)
        foot = world[:, column[leg.label]]
        heel = foot[:, :3, 3]
        toe = foot[:, :3, :3] @ np.array(leg.toe_offset) + heel
        yield (
            leg.label,
            {"heel": find_contacts(heel, thresholds), "toe": find_contacts(toe, thresholds)},
        )
    for ik in setup.ik_feet:
        thresholds = setup.thresholds(ik.label, ik.armature, fps)
        position = world[:, column[ik.label], :3, 3]
        yield ik.label, {"control": find_contacts(position, thresholds)}


def _leg_length(world: np.ndarray, column: dict[str, int], leg: Leg) -> float:
    """A leg's length (world units) as captured in ``world`` (F, C, 4, 4): hip
    to knee to ankle, the median over the frames. Whatever scales the
    character (its object, a parent, a scaled root bone), its contacts are
    found at the same shares of its leg."""
    hip, knee, ankle = (
        world[:, column[f"{leg.armature}:{bone}"], :3, 3]
        for bone in (leg.thigh, leg.shin, leg.foot)
    )
    lengths = np.linalg.norm(knee - hip, axis=1) + np.linalg.norm(ankle - knee, axis=1)
    return float(np.median(lengths))


def detect_contacts(samples: SampleSet, setup: PlantSetup, fps: float) -> list[Contact]:
    """Every foot's contacts in the captured source motion (see
    ``kernel.contacts``), with thresholds scaled by the character's height: a
    foot is on the ground while its heel or its toe is."""
    out = []
    for label, parts in _part_runs(samples, setup, fps):
        out += _frame_contacts(merged(*parts.values()), samples.frames, label)
    return out


def contact_parts(
    lattice_object: bpy.types.Object, contacts: list[Contact], fps: float | None = None
) -> dict:
    """{contact: "heel", "toe", "heel and toe" or "control"}: what of the foot
    stands during each contact in the source motion (an edited contact where
    neither does: "")."""
    from ..capture.samples import stored_samples

    samples = stored_samples(lattice_object)
    setup = plant_setup_of(lattice_object)
    fps = setup.fps if fps is None else fps
    frames = samples.frames
    out = {}
    runs = dict(_part_runs(samples, setup, fps))
    for contact in contacts:
        first, last = np.searchsorted(frames, [contact.start, contact.end])
        out[contact] = standing_parts(runs.get(contact.foot, {}), first, last)
    return out


def _runs(contacts: list[Contact], foot: str, frames: np.ndarray) -> np.ndarray:
    """(K, 2) frame indices of a foot's contacts, clipped to the range, joined
    where they overlap."""
    first, last = frames[0], frames[-1]
    runs = [
        (max(c.start, first), min(c.end, last))
        for c in contacts
        if c.foot == foot and c.end >= first and c.start <= last
    ]
    indices = np.searchsorted(frames, np.array(runs, dtype=float).reshape(-1, 2))
    return merged(indices.astype(int).reshape(-1, 2))


@dataclass
class PlantReport:
    """What keeping the feet planted did.

    Attributes:
        added: labels of the leg bones captured only to keep the feet planted.
        contacts: foot label -> number of contacts held.
        lowered: root label -> frames (scene) where the root was lowered.
        max_lowering: root label -> the largest lowering (world units).
        out_of_reach: foot label -> frames where the leg could not reach its
            foot even with the root lowered.
        kept_plain: foot label -> [first, last, why] (scene frames) of the
            contacts left on the plain warp: planting would have slid more, or
            the leg could not reach.
    """

    enabled: bool = True
    added: list[str] = field(default_factory=list)  # the legs captured for planting
    missing: dict[str, str] = field(default_factory=dict)  # armature -> why no feet
    contacts: dict[str, int] = field(default_factory=dict)
    lowered: dict[str, list[int]] = field(default_factory=dict)
    max_lowering: dict[str, float] = field(default_factory=dict)
    out_of_reach: dict[str, list[int]] = field(default_factory=dict)
    kept_plain: dict[str, list[list]] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def notes(self) -> str:
        """The armatures whose feet were not found (and what to do) and the
        contacts left on the plain warp, in a phrase ("" for none)."""
        notes = [
            f"no feet found on '{name}' ({why}): name them with Feet (--feet ARMATURE:BONE_GLOB)"
            for name, why in self.missing.items()
        ]
        for foot, kept in self.kept_plain.items():
            spans = ", ".join(f"{a}-{b} ({why})" for a, b, why in kept)
            notes.append(f"{foot} kept on the plain warp at frames {spans}")
        return "; ".join(notes)


def _held(
    target: np.ndarray,
    source: np.ndarray,
    runs: np.ndarray | None,
    lattices: Sequence[Lattice],
    keep_axis: int | None,
    blend: int = BLEND_FRAMES,
):
    """A foot's target (F, 4, 4) with the lattice's animation frozen during its
    contacts (``kernel.contacts.frozen_warp``), blended in and out over
    ``blend`` frames outside them, and the holding weight (F,)."""
    weight, anchor = holding(len(target), runs, blend)
    held = frozen_warp(lattices, source, anchor, weight, keep_axis)
    return (target if held is None else blended(target, held, weight)), weight


@dataclass
class _Pose:
    """What planting works on: the targets being planted (``out``, F, C, 4, 4),
    the warp's own targets, the source world matrices (both F, C, 4, 4), the
    control columns by label and the frames (F,)."""

    out: np.ndarray
    targets: np.ndarray
    world: np.ndarray
    column: dict[str, int]
    frames: np.ndarray
    inverses: dict = field(default_factory=dict)  # root column -> its source's inverse

    def root_column(self, armature: str, root: str) -> int | None:
        """The column of an armature's root control (None for none)."""
        return self.column.get(f"{armature}:{root}") if root else None

    def carry(self, root_column: int) -> np.ndarray:
        """(F, 4, 4) what moves a bone hanging unchanged from the root (so far)."""
        if root_column is None:
            return np.broadcast_to(np.eye(4), self.targets[:, 0].shape)
        if root_column not in self.inverses:  # asked for again at every pass
            self.inverses[root_column] = affine_inverse(self.world[:, root_column])
        return self.out[:, root_column] @ self.inverses[root_column]


def planted_targets(
    samples: SampleSet,
    targets: np.ndarray,
    setup: PlantSetup,
    contacts: list[Contact],
    enabled: bool = True,
    lattices: Sequence[Lattice] = (),
    keep_axis: int | None = None,
    rows: np.ndarray | None = None,
    pinned: Collection[str] = (),
    world: np.ndarray | None = None,
) -> tuple[np.ndarray, PlantReport]:
    """The warp's targets (F, C, 4, 4) with the feet kept planted (``enabled``)
    or, off, with the legs captured for it following their roots unchanged.
    ``lattices``: the warp's lattice per frame (one for a still lattice);
    ``rows``: the indices of the sample frames the targets are at (default all:
    a part of the range gets no lowering eased in from outside it); ``pinned``:
    labels of controls the animator pinned, whose place a root lowering would
    break (their legs then report what they cannot reach). ``world`` may give
    the samples' world matrices (F, C, 4, 4), computed before."""
    report = PlantReport(enabled, list(setup.added), dict(setup.missing))
    frames = np.atleast_1d(samples.frames[slice(None) if rows is None else rows])
    if enabled:
        for foot in setup.feet:
            report.contacts[foot] = len(_runs(contacts, foot, frames))
    # IK feet through a still lattice are still already: nothing to hold.
    if not setup.legs and (not enabled or len(lattices) <= 1):
        return targets.copy(), report
    rows = slice(None) if rows is None else rows
    world = samples.world_matrices() if world is None else world
    pose = _Pose(
        targets.copy(),
        targets,
        world[rows],
        {ref.label: c for c, ref in enumerate(samples.controls)},
        np.atleast_1d(samples.frames[rows]),
    )
    held = _Holds(pose, setup, contacts, lattices, keep_axis)
    if enabled:
        for ik in setup.ik_feet:
            pose.out[:, pose.column[ik.label]] = held(ik.label)[0]
    for (armature, root), legs in _by_root(setup.legs).items():
        if enabled:
            _plant_group(pose, _group(pose, setup, contacts, legs, pinned), held, report)
        else:
            _follow_root(pose, legs, pose.root_column(armature, root), set(setup.added))
    return pose.out, report


class _Holds:
    """``held(label, runs)``: a foot's held target (F, 4, 4) and holding weight
    (F,) for contacts ``runs`` ((K, 2) frame indices; default its own), worked
    out once per foot and contacts (the passes of ``_plant_group`` ask again
    for the feet whose contacts they keep)."""

    def __init__(
        self,
        pose: _Pose,
        setup: PlantSetup,
        contacts: list[Contact],
        lattices: Sequence[Lattice],
        keep_axis: int | None,
    ):
        self.pose, self.setup, self.contacts = pose, setup, contacts
        self.lattices, self.keep_axis = lattices, keep_axis
        self.armature = {foot.label: foot.armature for foot in (*setup.legs, *setup.ik_feet)}
        self.done: dict = {}

    def __call__(self, label: str, runs: np.ndarray | None = None):
        runs = _runs(self.contacts, label, self.pose.frames) if runs is None else runs
        key = (label, runs.shape, runs.astype(int).tobytes())
        if key not in self.done:
            c = self.pose.column[label]
            blend = self.setup.thresholds(label, self.armature[label]).blend
            source, target = self.pose.world[:, c], self.pose.targets[:, c]
            self.done[key] = _held(target, source, runs, self.lattices, self.keep_axis, blend)
        return self.done[key]


def _group(
    pose: _Pose,
    setup: PlantSetup,
    contacts: list[Contact],
    legs: list[Leg],
    pinned: Collection[str],
) -> _Group:
    """The legs of one root as ``_plant_group`` plants them: their contacts,
    the root's column and how far it may be lowered (not at all when the
    animator pinned it)."""
    armature, root = legs[0].armature, legs[0].root
    runs = {leg.label: _runs(contacts, leg.label, pose.frames) for leg in legs}
    fixed = f"{armature}:{root}" in set(pinned)
    limit = 0.0 if fixed else MAX_LOWERING * setup.heights.get(armature, 0.0)
    group = _Group(legs, runs, pose.root_column(armature, root), limit, set(setup.added))
    group.blends = {leg.label: setup.thresholds(leg.label, leg.armature).blend for leg in legs}
    return group


def _by_root(legs: list[Leg]) -> dict[tuple[str, str], list[Leg]]:
    """(armature, root control) -> the legs hanging from it."""
    groups: dict[tuple[str, str], list[Leg]] = {}
    for leg in legs:
        groups.setdefault((leg.armature, leg.root), []).append(leg)
    return groups


def _follow_root(pose: _Pose, legs: list[Leg], root_column: int, added: set[str]) -> None:
    """Plants off: the legs' bones captured only for planting hang from their
    root unchanged."""
    carry = pose.carry(root_column)
    bones = {f"{leg.armature}:{b}" for leg in legs for b in (leg.thigh, leg.shin, leg.foot)}
    for label in bones & added:
        pose.out[:, pose.column[label]] = carry @ pose.world[:, pose.column[label]]


def _leg_columns(pose: _Pose, leg: Leg) -> tuple[int, int, int]:
    return tuple(pose.column[f"{leg.armature}:{b}"] for b in (leg.thigh, leg.shin, leg.foot))


@dataclass
class _Group:
    """The legs of one root: their contacts (label -> (K, 2) frame indices),
    the root's column (None for none), how far it may be lowered (world
    units) and the labels of the bones captured only for planting."""

    legs: list[Leg]
    runs: dict[str, np.ndarray]
    root_column: int | None
    limit: float
    added: set[str]
    blends: dict[str, int] = field(default_factory=dict)  # label -> hold blend (frames)


def _plant_group(pose: _Pose, group: _Group, held: _Holds, report: PlantReport) -> None:
    """Plant the legs of one root, never worse than off: a contact where the
    planted foot would slide more than the plain warp's (where the leg cannot
    reach its hold, or the hold moves) keeps the plain warp (blended in and
    out like a hold) and is reported with its frames. ``held(label, runs)`` gives a foot's held
    target (F, 4, 4) and holding weight (F,) for contacts ``runs``."""
    plain = _plain_feet(pose, group)
    solves = _Solves(pose, group.legs, plain)
    columns = [c for leg in group.legs for c in _leg_columns(pose, leg)]
    if group.root_column is not None:
        columns.append(group.root_column)
    saved = pose.out[:, columns].copy()
    dropped: dict[str, dict[tuple[int, int], str]] = {leg.label: {} for leg in group.legs}
    # Passes without the contacts the last gave up, until none is worse (each
    # pass gives up one at least, so at most one pass per contact).
    for _ in range(1 + sum(len(r) for r in group.runs.values())):
        pose.out[:, columns] = saved
        feet = {}
        for leg in group.legs:
            kept = np.array(
                [r for r in group.runs[leg.label] if tuple(r) not in dropped[leg.label]]
            )
            target, weight = held(leg.label, kept.reshape(-1, 2))
            if dropped[leg.label]:
                given_up = np.array(list(dropped[leg.label]))
                blend = held(leg.label, given_up)[1]  # the plain warp, eased like a hold
                target = blended(target, plain[leg.label], blend)
                # Solved hard to it: a root lowered for the other legs does not
                # carry a foot kept on the plain warp.
                weight = np.maximum(weight, blend)
            feet[leg.label] = (target, weight)
        missed = _plant_legs(pose, group.legs, feet, group.root_column, group.limit, report, solves)
        worse = _worse_contacts(pose, group, solves, missed, dropped)
        if not worse:
            break
        for label, found in worse.items():
            dropped[label].update(found)
    for label, found in dropped.items():
        if found:
            report.contacts[label] = report.contacts.get(label, 0) - len(found)
            report.kept_plain[label] = [
                [int(pose.frames[a]), int(pose.frames[b]), why]
                for (a, b), why in sorted(found.items())
            ]


def _plain_feet(pose: _Pose, group: _Group) -> dict[str, np.ndarray]:
    """Label -> (F, 4, 4) each foot as plain warp leaves it (plants off): a
    captured foot hanging from the root unchanged, a warped control its target."""
    carry = pose.carry(group.root_column)
    out = {}
    for leg in group.legs:
        foot = _leg_columns(pose, leg)[2]
        out[leg.label] = (
            carry @ pose.world[:, foot] if leg.label in group.added else pose.targets[:, foot]
        )
    return out


def _worse_contacts(
    pose: _Pose, group: _Group, solves: _Solves, missed: dict, dropped: dict
) -> dict:
    """Label -> {(first, last): why} of the contacts (frame indices) held now
    where the planted foot, as solved (the root lowered), travels further than
    the plain warp's (``solves.plain_steps``) over the contact and its blend
    frames: the leg does not reach its target there ("out of reach"), or the
    hold itself moves."""
    out: dict[str, dict[tuple[int, int], str]] = {}
    for leg in group.legs:
        foot = _leg_columns(pose, leg)[2]
        misses = missed.get(leg.label, np.zeros(len(pose.frames), bool))
        blend = group.blends.get(leg.label, BLEND_FRAMES)
        # Each contact's path is a sum of these frame-to-frame steps (``_path``).
        steps = _steps(pose.out[:, foot, :3, 3])
        plain_steps = solves.plain_steps[leg.label]
        for a, b in group.runs[leg.label]:
            if (a, b) in dropped[leg.label]:
                continue
            first, last = max(0, a - blend), min(len(pose.frames) - 1, b + blend)
            planted = float(steps[first:last].sum())
            unplanted = float(plain_steps[first:last].sum())
            if planted > unplanted * (1.0 + 1e-6) + 1e-9 * max(1.0, unplanted):
                why = (
                    "out of reach" if misses[a : b + 1].any() else "slides more than the plain warp"
                )
                out.setdefault(leg.label, {})[(int(a), int(b))] = why
    return out


def _path(positions: np.ndarray) -> float:
    """Length (units) of the path through the rows of ``positions`` (N, 3)."""
    return float(_steps(positions).sum())


def _steps(positions: np.ndarray) -> np.ndarray:
    """(N - 1,) lengths (units) of the steps between the rows of ``positions`` (N, 3)."""
    return np.linalg.norm(np.diff(positions, axis=0), axis=1)


class _Solves:
    """What the passes of ``_plant_group`` share, worked out once: per leg its
    ``SourceLeg`` and the steps of its plain foot (``_steps``); and what the
    last pass solved (``_plant_legs``): a pass whose root lowering and foot
    target and weight (the same arrays, from ``_Holds``) are the last's gets
    the same leg, unsolved again."""

    def __init__(self, pose: _Pose, legs: list[Leg], plain: dict[str, np.ndarray]):
        self.sources, self.plain_steps = {}, {}
        for leg in legs:
            thigh, shin, foot = (pose.world[:, c, :3, 3] for c in _leg_columns(pose, leg))
            self.sources[leg.label] = SourceLeg.of(thigh, shin, foot)
            if leg.label in plain:
                self.plain_steps[leg.label] = _steps(plain[leg.label][:, :3, 3])
        self.planted: dict[str, tuple] = {}  # label -> (target, weight, PlantedLeg)
        self.lowering: tuple | None = None  # (the PlantedLegs, their root lowering)
        self.solved: dict[str, tuple] = {}  # label -> (target, weight, lowering, solve)

    def planted_leg(
        self, pose: _Pose, leg: Leg, carry: np.ndarray, target: np.ndarray, weight: np.ndarray
    ) -> PlantedLeg:
        """The leg's ``PlantedLeg`` for its foot's ``target`` (F, 4, 4) and ``weight`` (F,)."""
        last = self.planted.get(leg.label)
        if last is not None and last[0] is target and last[1] is weight:
            return last[2]
        thigh, shin, foot = _leg_columns(pose, leg)
        hip = (carry @ pose.world[:, thigh])[:, :3, 3]
        joints = (pose.world[:, c, :3, 3] for c in (thigh, shin, foot))
        planted = PlantedLeg.of(*joints, hip, target[:, :3, 3], weight, self.sources[leg.label])
        self.planted[leg.label] = (target, weight, planted)
        return planted

    def root_lowering(self, planted: list[PlantedLeg], limit: float) -> np.ndarray:
        """``kernel.limb_ik.root_lowering`` of the legs ``planted`` (the last
        pass's when they are its legs)."""
        last = self.lowering
        if last is not None and len(last[0]) == len(planted):
            if all(a is b for a, b in zip(last[0], planted, strict=True)):
                return last[1]
        lowering = root_lowering(planted, UP, limit, LOWERING_RADIUS)
        self.lowering = (planted, lowering)
        return lowering

    def solve(
        self,
        pose: _Pose,
        leg: Leg,
        carry: np.ndarray,
        target: np.ndarray,
        weight: np.ndarray,
        lowering: np.ndarray,
    ) -> tuple:
        """``solve_leg`` of a leg for its foot's ``target`` and ``weight``, the
        root lowered by ``lowering`` (F,) and carried by ``carry`` (F, 4, 4)."""
        last = self.solved.get(leg.label)
        if (
            last is not None
            and last[0] is target
            and last[1] is weight
            and np.array_equal(last[2], lowering)
        ):
            return last[3]
        thigh, shin, foot = _leg_columns(pose, leg)
        world = pose.world
        solved = solve_leg(
            world[:, thigh],
            world[:, shin],
            world[:, foot, :3, 3],
            carry,
            target[:, :3, 3],
            pose.targets[:, shin, :3, 3],
            1.0 - weight,
            self.sources[leg.label],
        )
        self.solved[leg.label] = (target, weight, lowering, solved)
        return solved


def _plant_legs(
    pose: _Pose,
    legs: list[Leg],
    feet: dict,
    root_column: int,
    limit: float,
    report: PlantReport,
    solves: _Solves | None = None,
) -> dict:
    """Solve the legs of one root (in ``pose.out``) for their feet's held
    targets (label -> ((F, 4, 4), holding weight (F,))), the root lowered
    where a foot on the ground is out of reach, at most ``limit``. Returns
    label -> (F,) where a leg misses its target on the ground. ``solves``: the
    ``_Solves`` of the group's passes (default none before)."""
    carry = pose.carry(root_column)
    solves = _Solves(pose, legs, {}) if solves is None else solves
    planted = [solves.planted_leg(pose, leg, carry, *feet[leg.label]) for leg in legs]
    # Lowered for the feet on the ground; in the air a leg eases towards a
    # target it cannot reach (soft IK) and the root keeps its warp.
    lowering = solves.root_lowering(planted, limit if root_column is not None else 0.0)
    longest_reach = max(float(np.max(leg.reach)) for leg in planted)
    root_label = next((label for label, c in pose.column.items() if c == root_column), None)
    report.lowered.pop(root_label, None)
    report.max_lowering.pop(root_label, None)
    if root_column is not None and lowering.any():
        pose.out[:, root_column, :3, 3] -= lowering[:, None] * UP
        carry = pose.carry(root_column)
        # A lowering counts beyond 1e-9 units, or of the leg for legs under a unit
        # (a character at object scale 1e-8 is lowered as at scale 1).
        counts = lowering > 1e-9 * min(1.0, longest_reach)
        report.lowered[root_label] = pose.frames[counts].astype(int).tolist()
        report.max_lowering[root_label] = float(lowering.max())
    missed = {}
    for leg in legs:
        thigh, shin, foot = _leg_columns(pose, leg)
        target, weight = feet[leg.label]
        new_thigh, new_shin, end, reached = solves.solve(pose, leg, carry, target, weight, lowering)
        pose.out[:, thigh], pose.out[:, shin], pose.out[:, foot] = new_thigh, new_shin, target
        pose.out[:, foot, :3, 3] = end
        # Out of reach where it counts: on the ground (in the air, soft IK).
        missed[leg.label] = ~reached & (weight >= 1.0)
        report.out_of_reach.pop(leg.label, None)
        if missed[leg.label].any():
            report.out_of_reach[leg.label] = pose.frames[missed[leg.label]].astype(int).tolist()
    return missed


def scene_fps(scene: bpy.types.Scene) -> float:
    """Frames per second of a scene."""
    return scene.render.fps / (scene.render.fps_base or 1.0)


def plant_setup_of(lattice_object: bpy.types.Object) -> PlantSetup:
    """The feet stored on a Spacewarp lattice (none on one built before plants)."""
    text = lattice_object.get(PLANTS_KEY)
    return PlantSetup.from_json(text) if text else PlantSetup()


def store_contacts(settings: bpy.types.PropertyGroup, contacts: list[Contact]) -> None:
    """Keep contacts on a lattice's settings (saved with the file, editable)."""
    settings.contacts.clear()
    for contact in sorted(contacts, key=lambda c: (c.foot, c.start)):
        item = settings.contacts.add()
        item.foot, item.start, item.end = contact.foot, contact.start, contact.end


def stored_contacts(settings: bpy.types.PropertyGroup) -> list[Contact]:
    """The contacts on a lattice's settings, as the animator left them (a range
    given backwards counts from its smaller end)."""
    return [Contact(c.foot, min(c.start, c.end), max(c.start, c.end)) for c in settings.contacts]


def redetect_contacts(
    context: bpy.types.Context, lattice_object: bpy.types.Object
) -> list[Contact]:
    """Detect the contacts again from the captured source motion and store them
    (the animator's edits are replaced)."""
    from ..capture.samples import stored_samples

    samples = stored_samples(lattice_object)
    contacts = detect_contacts(samples, plant_setup_of(lattice_object), scene_fps(context.scene))
    store_contacts(lattice_object.spacewarp, contacts)
    return contacts


def add_contact(settings: bpy.types.PropertyGroup, foot: str, start: int, end: int) -> None:
    """A new contact of ``foot`` (a label) from ``start`` to ``end`` (scene frames)."""
    item = settings.contacts.add()
    item.foot, item.start, item.end = foot, min(start, end), max(start, end)
    settings.active_contact = len(settings.contacts) - 1


def remove_contact(settings: bpy.types.PropertyGroup, index: int) -> bool:
    """Remove contact ``index``; False when there is none there."""
    return remove_item(settings, "contacts", "active_contact", index)


#: What the last bake's planting did (``PlantReport.as_dict`` as JSON), for the panel.
PLANT_REPORT_KEY = "_spacewarp_plant_report"


def remember_plants(lattice_object: bpy.types.Object, plants: PlantReport | None) -> None:
    """Keep what a bake's planting did (a ``PlantReport``, or None) on the lattice."""
    lattice_object[PLANT_REPORT_KEY] = json.dumps(plants.as_dict() if plants is not None else {})


def feet_rows(lattice_object: bpy.types.Object) -> list[tuple[str, str]]:
    """(text, icon) lines the panel draws of a lattice's feet, from what is
    stored: per armature its feet (or why none, and that the Feet field names
    them), per foot its contacts, and after a bake the contacts it kept on the
    plain warp and why."""
    setup = plant_setup_of(lattice_object)
    contacts = stored_contacts(lattice_object.spacewarp)
    kept = json.loads(lattice_object.get(PLANT_REPORT_KEY, "{}")).get("kept_plain", {})
    rows = []
    for armature, feet in setup.feet_by_armature().items():
        rows.append((f"{armature}: feet {', '.join(feet)}", "ARMATURE_DATA"))
        for foot in feet:
            label = f"{armature}:{foot}"
            count = sum(1 for c in contacts if c.foot == label)
            rows.append((f"    {foot}: {count} contact{'' if count == 1 else 's'}", "BONE_DATA"))
            for first, last, why in kept.get(label, []):
                rows.append((f"    {foot} {first}-{last} kept on the plain warp ({why})", "ERROR"))
    for armature, why in setup.missing.items():
        rows.append((f"{armature}: no feet found ({why})", "ERROR"))
        rows.append(("    name them in the Feet field and build again", "BLANK1"))
    return rows
