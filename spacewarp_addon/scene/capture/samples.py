"""Sample sets: the controls' motion as Blender evaluates it. Where their
F-curves decide it, from the F-curves, all frames at once (``fcurves``); the
foot-skate risk bones below constraints ``constraint_model`` poses exactly,
from those; elsewhere one depsgraph evaluation per frame, read in bulk with
``foreach_get``.

Spaces: world; armature (pose matrices); bone-local / object-local channels.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import bpy

import numpy as np

from ..blender.actions import path_bone
from ..blender.controls import CHANNEL_WIDTHS, ControlRef, bones_by_armature, object_controls
from ..blender.frames import evaluating_only, set_frame, suspended
from . import fcurves
from .constraint_model import CaptureModel, Unmodeled

#: The key under which a Spacewarp lattice object keeps its captured source motion.
SAMPLES_KEY = "_spacewarp_samples"

#: The transform channels captured per bone or object, and their widths.
CHANNELS = CHANNEL_WIDTHS


@dataclass
class ArmatureSamples:
    """One armature object over F frames.

    Attributes:
        name: the armature object.
        bones: the controls and all their ancestors, parents first (B names).
        world: (F, 4, 4) the armature object's world matrices.
        pose: (F, B, 4, 4) pose matrices, armature space.
        channels: name -> (F, B, width) bone-local channel values.
        extra: more bones' (F, 4, 4) pose matrices by name, for the foot-skate
            warnings (IK chain roots and targets, FK end effectors); an IK
            chain's root posed from the F-curves has its head as evaluated and
            its axes before the IK solve (the warnings read its head alone).
    """

    name: str
    bones: list[str]
    world: np.ndarray
    pose: np.ndarray
    channels: dict[str, np.ndarray]
    extra: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class ObjectSamples:
    """One object control over F frames.

    Attributes:
        world: (F, 4, 4) world matrices.
        basis: (F, 4, 4) ``matrix_basis`` (channels and deltas).
        channels: name -> (F, width) channel values.
    """

    name: str
    world: np.ndarray
    basis: np.ndarray
    channels: dict[str, np.ndarray]


@dataclass
class SampleSet:
    """The captured motion of a list of controls over frames ``frames`` (F,)."""

    frames: np.ndarray
    controls: list[ControlRef]
    armatures: dict[str, ArmatureSamples] = field(default_factory=dict)
    objects: dict[str, ObjectSamples] = field(default_factory=dict)

    def world_matrices(self) -> np.ndarray:
        """(F, C, 4, 4) world matrices of the controls, in ``controls`` order."""
        out = np.empty((len(self.frames), len(self.controls), 4, 4))
        for c, ref in enumerate(self.controls):
            if ref.is_bone:
                arm = self.armatures[ref.object_name]
                b = arm.bones.index(ref.bone_name)
                out[:, c] = arm.world @ arm.pose[:, b]
            else:
                out[:, c] = self.objects[ref.object_name].world
        return out

    # -- storage in ID properties (saved with the .blend) -----------------------------

    def to_idprop(self) -> dict:
        data = {
            "frames": self.frames.astype(float),
            "controls": "\n".join(ref.label for ref in self.controls),
            "armatures": {},
            "objects": {},
        }
        for name, arm in self.armatures.items():
            data["armatures"][name] = {
                "bones": "\n".join(arm.bones),
                "world": arm.world.ravel(),
                "pose": arm.pose.ravel(),
                **{k: v.ravel() for k, v in arm.channels.items()},
                "extra_names": "\n".join(arm.extra),
                "extra_pose": np.array(list(arm.extra.values())).ravel(),
            }
        for name, ob in self.objects.items():
            data["objects"][name] = {
                "world": ob.world.ravel(),
                "basis": ob.basis.ravel(),
                **{k: v.ravel() for k, v in ob.channels.items()},
            }
        return data

    @classmethod
    def from_idprop(cls, data: dict) -> SampleSet:
        frames = np.array(data["frames"], dtype=float)  # a copy: ID property memory goes away
        f = len(frames)
        controls = [ControlRef.parse(s) for s in str(data["controls"]).split("\n") if s]
        samples = cls(frames, controls)
        for name, arm in data["armatures"].items():
            bones = str(arm["bones"]).split("\n")
            b = len(bones)
            samples.armatures[name] = ArmatureSamples(
                name,
                bones,
                np.array(arm["world"], float).reshape(f, 4, 4),
                np.array(arm["pose"], float).reshape(f, b, 4, 4),
                {k: np.array(arm[k], float).reshape(f, b, w) for k, w in CHANNELS.items()},
            )
            names = [n for n in str(arm.get("extra_names", "")).split("\n") if n]
            if names:
                extra = np.array(arm["extra_pose"], float).reshape(len(names), f, 4, 4)
                samples.armatures[name].extra = dict(zip(names, extra, strict=True))
        for name, ob in data["objects"].items():
            samples.objects[name] = ObjectSamples(
                name,
                np.array(ob["world"], float).reshape(f, 4, 4),
                np.array(ob["basis"], float).reshape(f, 4, 4),
                {k: np.array(ob[k], float).reshape(f, w) for k, w in CHANNELS.items()},
            )
        return samples


def bones_with_ancestors(armature_object: bpy.types.Object, bone_names: Iterable[str]) -> list[str]:
    """The named bones and all their ancestors, parents first (armature order)."""
    bones = armature_object.data.bones
    wanted = set()
    for name in bone_names:
        bone = bones[name]
        wanted.add(bone.name)
        wanted.update(p.name for p in bone.parent_recursive)
    # Blender keeps bones ordered parents first.
    return [b.name for b in bones if b.name in wanted]


def dependency_bones(armature_object: bpy.types.Object, bone_names: Iterable[str]) -> set[str]:
    """Bones whose evaluation the named bones depend on: their ancestors, the
    bones their constraints target and what drives those constraints, closed
    under the same rules. Everything else in the armature can be skipped."""
    pose = armature_object.pose.bones
    rules = fcurves.BoneRules(armature_object)
    drivers_by_bone: dict[str, list] = {}
    adt = armature_object.animation_data
    for fcurve in adt.drivers if adt else ():
        bone = path_bone(fcurve.data_path)
        if bone is not None:
            drivers_by_bone.setdefault(bone, []).append(fcurve.driver)
    needed: set[str] = set()
    pending = list(bone_names)
    while pending:
        name = pending.pop()
        if name in needed or name not in pose:
            continue
        added = bones_with_ancestors(armature_object, [name])
        needed.update(added)
        for bone in added:
            for con in pose[bone].constraints:
                for target in _targets_read(bone, con, rules):
                    if getattr(target, "target", None) == armature_object and target.subtarget:
                        pending.append(target.subtarget)
            for driver in drivers_by_bone.get(bone, ()):
                for variable in driver.variables:
                    for target in variable.targets:
                        if target.id == armature_object and target.bone_target:
                            pending.append(target.bone_target)
                        elif target.id == armature_object:
                            bone_name = path_bone(target.data_path)
                            if bone_name:
                                pending.append(bone_name)
    return needed


def _targets_read(bone: str, con: bpy.types.Constraint, rules: fcurves.BoneRules) -> list:
    """The targets whose bones a constraint of ``bone`` reads: an Armature
    constraint skips each target of weight 0 (Blender reads nothing of it)
    whose weight stays 0 at every frame (``rules``: ``BoneRules``)."""
    if con.type != "ARMATURE":
        return [con]
    escape = bpy.utils.escape_identifier
    path = f'pose.bones["{escape(bone)}"].constraints["{escape(con.name)}"].targets'
    return [
        target
        for i, target in enumerate(con.targets)
        if target.weight > 0.0 or not rules.steady(f"{path}[{i}].weight")
    ]


#: A data path into the armature data's bones (B-Bone settings drivers drive).
_DATA_BONE_PATH = re.compile(r'^bones\["((?:[^"\\]|\\.)*)"\]')


def _unneeded_drivers(armature_object: bpy.types.Object, needed: set[str]) -> list:
    """The live drivers of the object's pose bones and of its armature data's
    bones outside ``needed``: what they drive changes no needed bone."""
    adt = armature_object.animation_data
    drivers = [
        fcurve
        for fcurve in (adt.drivers if adt else ())
        if not fcurve.mute
        and (path_bone(fcurve.data_path) or "") not in needed
        and fcurve.data_path.startswith("pose.bones[")
    ]
    data = armature_object.data
    if data.users == 1 and data.library is None and data.animation_data is not None:
        # Only an armature no other object shows: its drivers serve this one alone.
        for fcurve in data.animation_data.drivers:
            match = _DATA_BONE_PATH.match(fcurve.data_path)
            if match and not fcurve.mute:
                if bpy.utils.unescape_identifier(match.group(1)) not in needed:
                    drivers.append(fcurve)
    return drivers


@contextlib.contextmanager
def skipping_unneeded_bones(
    armature_object: bpy.types.Object, bone_names: Iterable[str]
) -> Iterator[None]:
    """Within the block, constraints and drivers of bones the named bones do not
    depend on are switched off, so each evaluation costs only what they need (a
    Rigify rig evaluates about twice as fast for its world-space controls).
    Everything is switched back on exit."""
    needed = dependency_bones(armature_object, bone_names)
    constraints = [
        con
        for pb in armature_object.pose.bones
        if pb.name not in needed
        for con in pb.constraints
        if con.enabled
    ]
    drivers = _unneeded_drivers(armature_object, needed)
    editable = armature_object.library is None
    if editable:
        for con in constraints:
            con.enabled = False
        for fcurve in drivers:
            fcurve.mute = True
    try:
        yield
    finally:
        if editable:
            for con in constraints:
                con.enabled = True
            for fcurve in drivers:
                fcurve.mute = False


class _ArmatureReader:
    """Per-frame buffers of one armature object: every pose bone's pose matrix
    and channels, filled by one ``foreach_get`` per attribute and frame into
    float32 rows (as Blender gives them), turned into matrices once, per bone
    asked for, after the frame loop."""

    def __init__(self, ob: bpy.types.Object, bone_names: Iterable[str], frames: int):
        self.ob = ob
        self.count = len(ob.pose.bones)
        self.index = {b.name: i for i, b in enumerate(ob.pose.bones)}
        self.bones = bones_with_ancestors(ob, bone_names)
        self.matrices = np.empty((frames, self.count * 16), np.float32)
        self.world = np.empty((frames, 4, 4))
        self.channels = {
            k: np.empty((frames, self.count * w), np.float32) for k, w in CHANNELS.items()
        }

    def read(self, i: int) -> None:
        bones = self.ob.pose.bones
        bones.foreach_get("matrix", self.matrices[i])
        self.world[i] = np.array(self.ob.matrix_world)
        for k, buffer in self.channels.items():
            bones.foreach_get(k, buffer[i])

    def pose_of(self, i: int) -> np.ndarray:
        """(F, 4, 4) pose matrices of pose bone number ``i``, armature space."""
        f = len(self.matrices)
        # foreach_get gives each matrix column by column.
        return (
            self.matrices[:, 16 * i : 16 * (i + 1)]
            .reshape(f, 4, 4)
            .transpose(0, 2, 1)
            .astype(float)
        )


class _ObjectReader:
    """Per-frame buffers of one object control: world, basis and channels."""

    def __init__(self, ob: bpy.types.Object, frames: int):
        self.ob = ob
        self.world = np.empty((frames, 4, 4))
        self.basis = np.empty((frames, 4, 4))
        self.channels = {k: np.empty((frames, w)) for k, w in CHANNELS.items()}

    def read(self, i: int) -> None:
        ob = self.ob
        self.world[i] = np.array(ob.matrix_world)
        self.basis[i] = np.array(ob.matrix_basis)
        for k, buffer in self.channels.items():
            buffer[i] = getattr(ob, k)

    def samples(self) -> ObjectSamples:
        return ObjectSamples(self.ob.name, self.world, self.basis, self.channels)


def capture(
    context: bpy.types.Context, controls: list[ControlRef], frames: Iterable[float], **options
) -> SampleSet:
    """Capture the controls' evaluated motion at ``frames`` (a sequence of frame
    numbers), after constraints and drivers, as Blender shows it.

    Controls whose F-curves decide their motion are evaluated from them, all
    frames at once (``fcurves``); for the others, one ``frame_set`` per
    frame serves them all, per armature one ``foreach_get`` of all pose matrices
    and of each channel. ``options`` as ``capture_with_paths`` takes them
    (``extra_visible``, ``progress(i, n)`` as frames are done, ``extra_bones``
    (armature -> bone names) captured as pose matrices only, ``step_all`` to
    step frames for every control), which also says which way each went.
    """
    return capture_with_paths(context, controls, frames, **options)[0]


#: How a control was captured, in ``capture_with_paths``'s answer.
FROM_CURVES = "F-curves"


def capture_with_paths(
    context: bpy.types.Context,
    controls: list[ControlRef],
    frames: Iterable[float],
    extra_visible: Sequence[bpy.types.Object] = (),
    progress: Callable[[int, int], None] | None = None,
    extra_bones: dict[str, list[str]] | None = None,
    step_all: bool = False,
) -> tuple[SampleSet, dict[str, str]]:
    """``capture``, and how: (SampleSet, {control label: ``FROM_CURVES`` or
    "frames (why)"}); the extra bones stepped, if any, under "extra bones"."""
    extra_bones = extra_bones or {}
    frames = np.asarray(list(frames), dtype=float)
    times = fcurves.scene_times(context.scene, frames)
    by_armature = bones_by_armature(controls)
    plans, object_plans = _plans(context.scene, controls, extra_bones, step_all)
    with contextlib.ExitStack() as stack:
        evaluation = _Evaluation(stack, context.scene, _visible(plans, object_plans, extra_visible))
        held = _read_held(evaluation, frames, plans)
        chains = {
            name: fcurves.Chain.of(bpy.data.objects[name], plan, held.get(name), times)
            for name, plan in plans.items()
            if plan.curves or plan.held
        }
        for name, chain in chains.items():
            plans[name].demote(bpy.data.objects[name], chain.sheared)
        modelled = _modelled_extras(context, plans, chains, controls, extra_bones, times)
        stepped = _stepped_capture(evaluation, frames, plans, object_plans, progress)
    if not evaluation.entered:
        # Nothing was evaluated: leave the scene evaluated at its frame, as a
        # frame loop leaves it (what the preview and undo expect).
        with suspended():
            scene = context.scene
            scene.frame_set(scene.frame_current, subframe=scene.frame_subframe)
    # Static objects' world matrices as evaluated (a parent just moved by a script too).
    depsgraph = context.evaluated_depsgraph_get()
    samples = SampleSet(frames, list(controls))
    for name, bones in by_armature.items():
        samples.armatures[name] = _merged_armature(
            bpy.data.objects[name],
            bones,
            extra_bones.get(name, []),
            chains.get(name),
            stepped["armatures"].get(name),
            depsgraph,
            modelled.get(name, {}),
        )
    for name, problem in object_plans.items():
        if problem is None:
            ob = bpy.data.objects[name]
            samples.objects[name] = ObjectSamples(
                name, *fcurves.object_from_curves(ob, times, depsgraph)
            )
        else:
            samples.objects[name] = stepped["objects"][name].samples()
    return samples, _paths(controls, plans, object_plans, extra_bones)


def _visible(plans: dict, object_plans: dict, extra: Sequence[bpy.types.Object]) -> list:
    """The objects a capture's stepped frames evaluate: its armatures, the objects
    their F-curves do not decide, and ``extra``."""
    return [
        *(bpy.data.objects[name] for name in plans),
        *(bpy.data.objects[name] for name, why in object_plans.items() if why is not None),
        *extra,
    ]


def _plans(
    scene: bpy.types.Scene,
    controls: Sequence[ControlRef],
    extra_bones: dict[str, list[str]],
    step_all: bool,
):
    """How each armature's bones (``ArmaturePlan``) and each object control
    (None: from its F-curves, else why not) are to be captured."""
    plans = {}
    for name, bones in bones_by_armature(controls).items():
        ob = bpy.data.objects[name]
        wanted = list(dict.fromkeys(bones + extra_bones.get(name, [])))
        wanted = [b for b in wanted if b in ob.pose.bones]
        plans[name] = (
            fcurves.ArmaturePlan(stepped=dict.fromkeys(wanted, "asked to"))
            if step_all
            else fcurves.plan_armature(ob, scene, wanted)
        )
    object_plans = {
        name: "asked to" if step_all else fcurves.object_problem(bpy.data.objects[name], scene)
        for name in object_controls(controls)
    }
    return plans, object_plans


def _paths(
    controls: Sequence[ControlRef],
    plans: dict[str, fcurves.ArmaturePlan],
    object_plans: dict[str, str | None],
    extra_bones: dict[str, list[str]],
) -> dict[str, str]:
    """Control label -> how it was captured; the extra bones stepped, if any."""
    paths = {}
    for ref in controls:
        if ref.is_bone:
            why = plans[ref.object_name].stepped.get(ref.bone_name)
        else:
            why = object_plans[ref.object_name]
        paths[ref.label] = FROM_CURVES if why is None else f"frames ({why})"
    controls_by_armature = bones_by_armature(controls)
    extras = sorted(
        {
            why
            for name, plan in plans.items()
            for bone, why in plan.stepped.items()
            if bone in extra_bones.get(name, ()) and bone not in controls_by_armature[name]
        }
    )
    if extras:
        paths["extra bones"] = f"frames ({'; '.join(extras)})"
    return paths


class _Evaluation:
    """The one ``evaluating_only`` block of a capture (on ``stack``), entered
    when something first needs the depsgraph."""

    def __init__(
        self,
        stack: contextlib.ExitStack,
        scene: bpy.types.Scene,
        objects: Sequence[bpy.types.Object],
    ):
        self.stack, self.scene, self.objects = stack, scene, objects
        self.entered = False

    def enter(self):
        if not self.entered:
            self.stack.enter_context(evaluating_only(self.scene, self.objects))
            self.entered = True
        return self.scene


def _read_held(
    evaluation: _Evaluation, frames: np.ndarray, plans: dict[str, fcurves.ArmaturePlan]
) -> dict:
    """Armature -> a one-frame reader of its held bones (their poses depend on
    nothing animated), evaluated once at the first frame."""
    held = {
        name: _ArmatureReader(bpy.data.objects[name], plan.held, 1)
        for name, plan in plans.items()
        if plan.held
    }
    if not held:
        return held
    scene = evaluation.enter()
    with contextlib.ExitStack() as stack:
        for reader in held.values():
            stack.enter_context(skipping_unneeded_bones(reader.ob, reader.bones))
        set_frame(scene, frames[0])
        for reader in held.values():
            reader.read(0)
    return held


def _modelled_extras(
    context: bpy.types.Context,
    plans: dict[str, fcurves.ArmaturePlan],
    chains: dict[str, fcurves.Chain],
    controls: Sequence[ControlRef],
    extra_bones: dict[str, list[str]],
    times: np.ndarray | None,
) -> dict:
    """Armature -> {extra bone: (F, 4, 4) pose} of the extra bones (not
    controls) that would step frames but whose constraints ``CaptureModel``
    poses exactly from the bones captured from their F-curves; each taken off
    its plan's stepped bones. An IK chain's root is posed before its IK solve:
    its head is the evaluated one, what the foot-skate warnings read of it."""
    controls_by_armature = bones_by_armature(controls)
    out = {}
    for name, plan in plans.items():
        chain = chains.get(name)
        ob = bpy.data.objects[name]
        wanted = [
            bone
            for bone in plan.stepped
            if bone in extra_bones.get(name, ()) and bone not in controls_by_armature[name]
        ]
        if chain is None or not wanted or fcurves.armature_problem(ob, context.scene):
            continue
        depsgraph = context.evaluated_depsgraph_get()
        world = np.array(ob.evaluated_get(depsgraph).matrix_world, dtype=float)
        world = np.broadcast_to(world, (len(chain.pose), 4, 4)).copy()
        model = CaptureModel(ob, chain.names, chain.pose, world, depsgraph, times)
        roots = {pb.name for pb in ob.pose.bones if pb.name in model.rules.in_ik_chain}
        for bone in wanted:
            try:
                pose = model.ik_root(bone) if bone in roots else model.pose(bone)
            except Unmodeled:
                continue
            out.setdefault(name, {})[bone] = fcurves.f32(pose)
            del plan.stepped[bone]
    return out


def _stepped_capture(
    evaluation: _Evaluation,
    frames: np.ndarray,
    plans: dict[str, fcurves.ArmaturePlan],
    object_plans: dict[str, str | None],
    progress: Callable[[int, int], None] | None,
) -> dict:
    """Readers filled by stepping frames, for what the F-curves do not decide:
    {"armatures": armature -> reader of its stepped bones, "objects": object
    -> reader}. Nothing is evaluated when there is none."""
    f = len(frames)
    armatures = {
        name: _ArmatureReader(bpy.data.objects[name], list(plan.stepped), f)
        for name, plan in plans.items()
        if plan.stepped
    }
    objects = {
        name: _ObjectReader(bpy.data.objects[name], f)
        for name, problem in object_plans.items()
        if problem is not None
    }
    readers = [*armatures.values(), *objects.values()]
    if not readers:
        return {"armatures": armatures, "objects": objects}
    scene = evaluation.enter()
    with contextlib.ExitStack() as stack:
        for name, reader in armatures.items():
            stack.enter_context(skipping_unneeded_bones(reader.ob, list(plans[name].stepped)))
        for i, frame in enumerate(frames):
            set_frame(scene, frame)
            if progress is not None and i % 32 == 0:
                progress(i, f)
            for reader in readers:
                reader.read(i)
    return {"armatures": armatures, "objects": objects}


def _merged_armature(
    ob: bpy.types.Object,
    control_bones: Sequence[str],
    extra_bones: Sequence[str],
    chain: fcurves.Chain | None,
    reader: _ArmatureReader | None,
    depsgraph: bpy.types.Depsgraph,
    modelled: dict[str, np.ndarray],
) -> ArmatureSamples:
    """One armature's samples: each bone from the stepped frames where it was
    stepped (``reader``), else from its F-curves or held pose (``chain``); the
    extra bones ``modelled`` (name -> (F, 4, 4) pose) as they are."""
    bones = bones_with_ancestors(ob, control_bones)
    f = len(reader.world) if reader is not None else len(chain.pose)
    from_frames = set(reader.bones) if reader is not None else set()
    column = {name: j for j, name in enumerate(chain.names)} if chain is not None else {}

    def source(name: str):
        if name in from_frames:
            i = reader.index[name]
            channels = {
                k: reader.channels[k].reshape(f, reader.count, w)[:, i].astype(float)
                for k, w in CHANNELS.items()
            }
            return reader.pose_of(i), channels
        j = column[name]
        return chain.pose[:, j], {k: chain.values[k][:, j].astype(float) for k in CHANNELS}

    pose = np.empty((f, len(bones), 4, 4))
    channels = {k: np.empty((f, len(bones), w)) for k, w in CHANNELS.items()}
    for b, name in enumerate(bones):
        pose[:, b], values = source(name)
        for k in CHANNELS:
            channels[k][:, b] = values[k]
    extra = {
        name: modelled[name] if name in modelled else source(name)[0].copy()
        for name in extra_bones
        if name in from_frames or name in column or name in modelled
    }
    if reader is not None:
        world = reader.world
    else:  # a static armature object
        matrix = np.array(ob.evaluated_get(depsgraph).matrix_world)
        world = np.broadcast_to(matrix, (f, 4, 4)).copy()
    return ArmatureSamples(ob.name, bones, world, pose, channels, extra)


#: Below this ratio of its shortest to its longest axis (for axes that are not
#: at right angles: of its volume to the box of its two longest), a world
#: matrix is flat at the float32 precision Blender stores transforms in.
FLAT_RATIO = 1e-6
#: Below this axis length (scene units per unit of the control's own space) a
#: control is drawn too small to warp: the leg solve's float precision is lost
#: (a CMU clip at object scale 1e-9 bends its knees 16 degrees off; at 1e-8 it
#: bakes as at scale 1, the smallest lattice scaled with it).
SMALLEST_SCALE = 5e-9


def _frames_where(samples: SampleSet, mask: np.ndarray) -> list[tuple[str, list[int]]]:
    """(label, frames) of the controls with ``mask`` (F, C) true at some frame."""
    return [
        (ref.label, samples.frames[mask[:, c]].astype(int).tolist())
        for c, ref in enumerate(samples.controls)
        if mask[:, c].any()
    ]


def unwarpable_controls(
    samples: SampleSet,
) -> tuple[list[tuple[str, list[int]]], list[tuple[str, list[int]]]]:
    """(collapsed, tiny): (label, frames) of the controls whose world matrix is
    flat or not finite at some frame (a parent, or the control itself, scaled
    to 0 on an axis: no warp of them is defined), and of those drawn with every
    axis shorter than ``SMALLEST_SCALE`` at some frame."""
    axes = samples.world_matrices()[..., :3, :3]  # (F, C, 3, 3), columns are the axes
    _, middle, longest = np.moveaxis(np.sort(np.linalg.norm(axes, axis=-2), axis=-1), -1, 0)
    volume = np.abs(np.einsum("...i,...i", axes[..., 0], np.cross(axes[..., 1], axes[..., 2])))
    with np.errstate(invalid="ignore", over="ignore"):
        # volume / (longest * middle) is the shortest axis for axes at right angles.
        flat = ~(volume > FLAT_RATIO * longest**2 * middle)  # NaN counts as flat
        tiny = ~flat & (longest < SMALLEST_SCALE)
    return _frames_where(samples, flat), _frames_where(samples, tiny)


def has_samples(lattice_object: bpy.types.Object | None) -> bool:
    """Whether a lattice object holds captured motion (under ``SAMPLES_KEY``);
    for callers that skip a lattice without it (overlays, panels)."""
    return lattice_object is not None and SAMPLES_KEY in lattice_object


def stored_samples(lattice_object: bpy.types.Object) -> SampleSet:
    """The captured motion stored on a Spacewarp lattice object; InputError
    when it has none (a plain lattice, or its samples removed)."""
    from ...kernel.errors import InputError

    if not has_samples(lattice_object):
        raise InputError(f"'{lattice_object.name}' has no captured motion: build the lattice again")
    return SampleSet.from_idprop(lattice_object[SAMPLES_KEY])
