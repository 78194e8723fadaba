"""Capture without stepping frames, where the F-curves decide the answer.

A bone control whose chain up to its armature has no constraint, driver, NLA
blend or anything else that changes its pose beyond its action's F-curves
gets its channels from ``kernel.fcurve_eval`` and its pose matrices from the
kernel's parent transforms (``kernel.channels``), all frames at once. Above
such a chain a bone may be *held*: its pose depends on nothing animated (a
Rigify parent switch: an Armature constraint on the static root, its weights
driven by a property nobody keys), so one evaluated frame gives it for all.
Below constraints, the foot-skate risk bones may be posed from these bones
(``constraint_model.CaptureModel``). Everything else is captured by stepping
frames (``samples.capture``).

Spaces: armature (pose matrices), bone-local (channels). Values are rounded
to float32, as ``foreach_get`` gives them when stepping frames.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import bpy

import numpy as np
from bpy_extras.anim_utils import action_get_channelbag_for_slot

from ...kernel.channels import (
    BoneGroup,
    BoneRest,
    Channels,
    basis_to_pose,
    compose_basis,
    rotation_matrices,
    rotation_path,
)
from ...kernel.fcurve_eval import CYCLE_MODES, EASINGS, EXTRAPOLATIONS, INTERPOLATIONS, Curves
from ...kernel.fcurve_eval import evaluate as evaluate_curves
from ...kernel.rotation import affine_inverse
from ..blender.actions import path_bone
from ..blender.controls import CHANNEL_WIDTHS, bone_rests

#: The transform channels a bone's F-curves may animate, and their widths.
TRANSFORMS = CHANNEL_WIDTHS
_PROPERTY = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]\.(\w+)$')


def _enum_codes(attribute: str, names: Sequence[str]) -> np.ndarray:
    """Lookup (max enum value + 1,) from Blender's ``Keyframe.attribute`` enum
    values to kernel codes (the index into ``names``)."""
    items = bpy.types.Keyframe.bl_rna.properties[attribute].enum_items
    lookup = np.zeros(max(item.value for item in items) + 1, dtype=np.int64)
    for item in items:
        lookup[item.value] = names.index(item.identifier)
    return lookup


def unmodeled(fcurve: bpy.types.FCurve) -> str | None:
    """Why the bulk evaluator cannot give this F-curve's values, or None."""
    if fcurve.mute or (fcurve.group is not None and fcurve.group.mute):
        return "muted F-curve"
    if len(fcurve.sampled_points) or not len(fcurve.keyframe_points):
        return "F-curve without keyframes"
    modifiers = list(fcurve.modifiers)
    if not modifiers:
        return None
    cycles = modifiers[0]
    if len(modifiers) > 1 or cycles.type != "CYCLES":
        return f"F-curve modifier {modifiers[-1].type.title()}"
    if cycles.mute or not cycles.active or cycles.use_restricted_range or cycles.use_influence:
        return "Cycles modifier with a range, influence or switched off"
    return None


def read_curves(fcurves: Sequence[bpy.types.FCurve]) -> Curves:
    """The kernel's ``Curves`` of F-curves (each ``unmodeled`` None), one read
    per keyframe attribute and curve."""
    interpolation = _enum_codes("interpolation", INTERPOLATIONS)
    easing = _enum_codes("easing", EASINGS)
    counts = [len(f.keyframe_points) for f in fcurves]
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    total = int(starts[-1])
    pairs = {k: np.empty(total * 2, np.float32) for k in ("co", "handle_left", "handle_right")}
    singles = {k: np.empty(total, np.float32) for k in ("back", "amplitude", "period")}
    enums = {k: np.empty(total, np.int32) for k in ("interpolation", "easing")}
    for fcurve, a, b in zip(fcurves, starts[:-1], starts[1:], strict=True):
        points = fcurve.keyframe_points
        for k, buffer in pairs.items():
            points.foreach_get(k, buffer[2 * a : 2 * b])
        for k, buffer in (*singles.items(), *enums.items()):
            points.foreach_get(k, buffer[a:b])
    cycles = np.zeros((len(fcurves), 4), dtype=np.int64)
    for i, fcurve in enumerate(fcurves):
        if len(fcurve.modifiers):
            m = fcurve.modifiers[0]
            modes = (CYCLE_MODES.index(m.mode_before), CYCLE_MODES.index(m.mode_after))
            cycles[i] = (modes[0], m.cycles_before, modes[1], m.cycles_after)
    return Curves(
        starts,
        pairs["co"].reshape(-1, 2),
        pairs["handle_left"].reshape(-1, 2),
        pairs["handle_right"].reshape(-1, 2),
        interpolation[enums["interpolation"]],
        easing[enums["easing"]],
        singles["back"],
        singles["amplitude"],
        singles["period"],
        np.array([EXTRAPOLATIONS.index(f.extrapolation) for f in fcurves], dtype=np.int64),
        cycles,
    )


def scene_times(scene: bpy.types.Scene, frames: Iterable[float]) -> np.ndarray | None:
    """(F,) float32 animation times of frame numbers (``float(frame) +
    subframe``, as ``frame_set`` gives them), or None where the scene remaps
    time (Time Remapping)."""
    if scene.render.frame_map_old != scene.render.frame_map_new:
        return None
    frames = np.asarray(frames, dtype=float)
    whole = np.floor(frames)
    return whole.astype(np.float32) + (frames - whole).astype(np.float32)


# -- what the F-curves decide ---------------------------------------------------------------

#: Object transform paths: an armature object animated on these moves its bones.
_OBJECT_TRANSFORMS = (
    *TRANSFORMS,
    "delta_location",
    "delta_rotation_euler",
    "delta_rotation_quaternion",
    "delta_scale",
    "rotation_mode",
)
#: Object types a constraint or driver may read as a fixed target, when static.
_FIXED_TYPES = ("EMPTY", "ARMATURE", "LIGHT", "CAMERA")


def _animdata_problem(ob: bpy.types.Object) -> str | None:
    """Why ``ob``'s animation is more than its active action, or None."""
    adt = ob.animation_data
    if adt is None:
        return None
    if adt.use_tweak_mode:
        return "NLA tweak mode"
    if adt.use_nla and any(not t.mute and len(t.strips) for t in adt.nla_tracks):
        return "NLA strips"
    if adt.action is not None and (
        adt.action_blend_type != "REPLACE" or adt.action_influence != 1.0
    ):
        return "action blending"
    return None


def action_fcurves(ob: bpy.types.Object) -> dict[tuple[str, int], object]:
    """(data_path, index) -> F-curve of ``ob``'s active action and slot."""
    adt = ob.animation_data
    if adt is None or adt.action is None:
        return {}
    bag = action_get_channelbag_for_slot(adt.action, adt.action_slot)
    return {(f.data_path, f.array_index): f for f in bag.fcurves} if bag else {}


def static_object(ob: bpy.types.Object | None, depth: int = 0) -> bool:
    """Whether nothing animates ``ob``'s world matrix (no action, driver, NLA or
    constraint on it or its parents)."""
    if ob is None:
        return True
    if depth > 64 or any(c.enabled for c in ob.constraints):
        return False
    adt = ob.animation_data
    if adt is not None and (adt.action is not None or len(adt.drivers) or len(adt.nla_tracks)):
        return False
    if ob.parent is not None and ob.parent_type != "OBJECT":
        return False
    return static_object(ob.parent, depth + 1)


def _moving_object_problem(
    ob: bpy.types.Object, fcurves: dict, drivers: Sequence[bpy.types.FCurve]
) -> str | None:
    """Why armature object ``ob`` may move (its bones' F-curves aside), or None."""
    if any(c.enabled for c in ob.constraints):
        return "constraint on the armature object"
    paths = {path for path, _ in fcurves} | {d.data_path for d in drivers}
    if paths & set(_OBJECT_TRANSFORMS):
        return "armature object animated"
    if ob.parent is not None and not (ob.parent_type == "OBJECT" and static_object(ob.parent)):
        return "armature object's parent moves"
    return None


def armature_problem(ob: bpy.types.Object, scene: bpy.types.Scene) -> str | None:
    """Why no bone of armature object ``ob`` can be captured from F-curves, or None."""
    if scene.render.frame_map_old != scene.render.frame_map_new:
        return "time remapping"
    if ob.data.pose_position != "POSE":
        return "armature in rest position"
    data_path = _posing_data_path(ob.data)
    if data_path:
        return f"armature data {data_path} animated"
    problem = _animdata_problem(ob)
    if problem:
        return problem
    adt = ob.animation_data
    return _moving_object_problem(ob, action_fcurves(ob), adt.drivers if adt else ())


#: Armature data paths that change pose matrices: a bone's inherit settings
#: and rest, the armature's pose position (B-Bone shape, visibility, bone
#: collections and custom properties change none).
_POSING_DATA = re.compile(
    r'^(?:bones\["(?:[^"\\]|\\.)*"\]\.(?:use_inherit_rotation|inherit_scale|'
    r"use_local_location|use_connect|use_relative_parent|head\w*|tail\w*|matrix\w*|"
    r"length|roll)|pose_position)"
)


def _posing_data_path(armature: bpy.types.Armature) -> str | None:
    """A data path of the armature data that animation or a driver changes and
    that may change a pose (an inherit setting), or None."""
    adt = armature.animation_data
    if adt is None:
        return None
    paths = [d.data_path for d in adt.drivers]
    if adt.action is not None:
        bag = action_get_channelbag_for_slot(adt.action, adt.action_slot)
        paths += [f.data_path for f in bag.fcurves] if bag else []
    return next((p for p in paths if _POSING_DATA.match(p)), None)


def _custom(attribute_path: str) -> bool:
    """Whether the rest of a bone path (after ``pose.bones["name"]``) is a
    custom property (``["prop"]``), which changes no pose by itself."""
    return attribute_path.startswith("[")


class BoneRules:
    """What decides each bone's pose in one armature object: its F-curves alone
    (``why_not_free`` None), or nothing animated (``held``)."""

    def __init__(self, ob: bpy.types.Object):
        self.ob = ob
        self.pose = ob.pose.bones
        self.fcurves = action_fcurves(ob)
        adt = ob.animation_data
        self.drivers = list(adt.drivers) if adt else []
        self.driven = {d.data_path for d in self.drivers}
        self.animated = {path for path, _ in self.fcurves}
        self.held_memo: dict[str, bool] = {}

    @cached_property
    def by_bone(self) -> dict[str, dict[str, list]]:
        """Bone -> {"fcurves": [(rest of path, fcurve)], "drivers": [fcurve]}."""
        out: dict[str, dict[str, list]] = {}
        prefix = len('pose.bones[""]')
        for (path, _), fcurve in self.fcurves.items():
            bone = path_bone(path)
            if bone is not None:
                rest = path[prefix + len(bpy.utils.escape_identifier(bone)) :]
                out.setdefault(bone, {"fcurves": [], "drivers": []})["fcurves"].append(
                    (rest, fcurve)
                )
        for driver in self.drivers:
            bone = path_bone(driver.data_path)
            if bone is not None:
                rest = driver.data_path[prefix + len(bpy.utils.escape_identifier(bone)) :]
                if not _custom(rest):
                    out.setdefault(bone, {"fcurves": [], "drivers": []})["drivers"].append(driver)
        return out

    @cached_property
    def in_ik_chain(self) -> set[str]:
        """Bones an IK or Spline IK constraint (anywhere in the armature) moves."""
        out = set()
        for pb in self.pose:
            for con in pb.constraints:
                if con.type in ("IK", "SPLINE_IK") and con.enabled:
                    chain = [pb, *pb.parent_recursive]
                    out.update(b.name for b in chain[: con.chain_count or len(chain)])
        return out

    def why_not_free(self, name: str) -> str | None:
        """Why the bone's pose is not its F-curves' (through its parent), or None."""
        pb = self.pose[name]
        if any(c.enabled for c in pb.constraints):
            return f"constraint on {name}"
        if name in self.in_ik_chain:
            return f"{name} in an IK chain"
        own = self.by_bone.get(name, {"fcurves": [], "drivers": []})
        if own["drivers"]:
            return f"driver on {name}"
        for rest, fcurve in own["fcurves"]:
            if _custom(rest):
                continue
            if rest.lstrip(".") not in TRANSFORMS:
                return f"{name}.{rest.lstrip('.')} animated"
            problem = unmodeled(fcurve)
            if problem:
                return f"{problem} on {name}"
        return None

    def steady(self, path: str) -> bool:
        """Whether property ``path`` of the armature object keeps its value at
        every frame: nothing but the active action animates the object, no
        F-curve of it keys the property, and its drivers read nothing that
        changes."""
        if path in self.animated or _animdata_problem(self.ob):
            return False
        return all(self._constant_driver(d) for d in self.drivers if d.data_path == path)

    def held(self, name: str) -> bool:
        """Whether the bone's pose depends on nothing animated (one evaluated
        frame gives it for all)."""
        if name not in self.held_memo:
            self.held_memo[name] = False  # a dependency loop is not held
            self.held_memo[name] = self._held(name)
        return self.held_memo[name]

    def _held(self, name: str) -> bool:
        pb = self.pose.get(name)
        if pb is None or name in self.in_ik_chain:
            return False
        own = self.by_bone.get(name, {"fcurves": [], "drivers": []})
        if any(not _custom(rest) for rest, _ in own["fcurves"]):
            return False
        if pb.parent is not None and not self.held(pb.parent.name):
            return False
        if not all(self._constant_driver(d) for d in own["drivers"]):
            return False
        return all(
            self._fixed_target(target, sub)
            for con in pb.constraints
            if con.enabled
            for target, sub in _constraint_targets(con)
        )

    def _fixed_target(self, target: bpy.types.ID | None, subtarget: str) -> bool:
        if target is None:
            return True
        if target == self.ob:
            return not subtarget or self.held(subtarget)
        return not subtarget and target.type in _FIXED_TYPES and static_object(target)

    def _constant_path(self, path: str) -> bool:
        """Whether property ``path`` of the armature object never changes."""
        if path in self.animated or path in self.driven:
            return False
        bone = path_bone(path)
        if bone is None:
            return True  # an object property: the object is static
        rest = path[len('pose.bones[""]') + len(bpy.utils.escape_identifier(bone)) :]
        return _custom(rest) or self.held(bone)

    def _constant_driver(self, driver_fcurve: bpy.types.FCurve) -> bool:
        driver = driver_fcurve.driver
        if not driver.is_valid or (
            driver.type == "SCRIPTED"
            and (driver.use_self or re.search(r"\bframe\b", driver.expression))
        ):
            return False
        for variable in driver.variables:
            if variable.type == "CONTEXT_PROP":
                return False
            for target in variable.targets[: 1 if variable.type == "SINGLE_PROP" else 2]:
                if not self._constant_target(variable.type, target):
                    return False
        return True

    def _constant_target(self, kind: str, target: bpy.types.DriverTarget) -> bool:
        owner = target.id
        if owner is None:
            return True
        if kind == "SINGLE_PROP":
            if owner == self.ob:
                return self._constant_path(target.data_path)
            if owner == self.ob.data:
                return True  # armature data: not animated (checked for the armature)
            adt = getattr(owner, "animation_data", None)
            if adt is not None and (adt.action or len(adt.drivers) or len(adt.nla_tracks)):
                return False
            return not isinstance(owner, bpy.types.Object) or static_object(owner)
        return self._fixed_target(owner, target.bone_target)


def _constraint_targets(con: bpy.types.Constraint) -> list[tuple]:
    """(target object, subtarget) pairs a constraint reads; Armature
    constraints' targets of weight 0 read nothing."""
    if con.type == "ARMATURE":
        return [(t.target, t.subtarget) for t in con.targets if t.weight != 0.0]
    out = []
    if hasattr(con, "target"):
        out.append((con.target, getattr(con, "subtarget", "") or ""))
    if hasattr(con, "targets"):
        out.extend((t.target, getattr(t, "subtarget", "") or "") for t in con.targets)
    if getattr(con, "owner_space", "") == "CUSTOM" or getattr(con, "target_space", "") == "CUSTOM":
        out.append((con.space_object, con.space_subtarget))
    return out


@dataclass
class ArmaturePlan:
    """How one armature object's bones are captured.

    Attributes:
        curves: bones whose poses come from their F-curves, parents first.
        held: bones read once (their poses depend on nothing animated).
        stepped: controls and extra bones read by stepping frames, with why.
    """

    curves: list[str] = field(default_factory=list)
    held: list[str] = field(default_factory=list)
    stepped: dict[str, str] = field(default_factory=dict)
    wanted: list[str] = field(default_factory=list)

    def demote(self, ob: bpy.types.Object, unmodeled: dict[str, str]) -> None:
        """Step frames for the wanted bones whose chains hold a bone of
        ``unmodeled`` (bone -> why) after all."""
        for name in self.wanted:
            if name in self.stepped:
                continue
            chain = [name, *(b.name for b in ob.data.bones[name].parent_recursive)]
            why = next((unmodeled[b] for b in chain if b in unmodeled), None)
            if why is not None:
                self.stepped[name] = why


def plan_armature(
    ob: bpy.types.Object, scene: bpy.types.Scene, bone_names: Iterable[str]
) -> ArmaturePlan:
    """How to capture the named bones (and their ancestors) of armature ``ob``."""
    plan = ArmaturePlan(wanted=list(bone_names))
    problem = armature_problem(ob, scene)
    if problem:
        plan.stepped = dict.fromkeys(bone_names, problem)
        return plan
    rules = BoneRules(ob)
    curves, held = set(), set()
    for name in bone_names:
        chain = [ob.pose.bones[name], *ob.pose.bones[name].parent_recursive]
        free = []
        reason = None
        for pb in chain:
            why = rules.why_not_free(pb.name)
            if why is None:
                free.append(pb.name)
                continue
            if not rules.held(pb.name):
                reason = why
            break
        if reason is not None:
            plan.stepped[name] = reason
            continue
        curves.update(free)
        held.update(p.name for p in chain[len(free) :])
    order = [b.name for b in ob.data.bones]
    plan.curves = [b for b in order if b in curves]
    plan.held = [b for b in order if b in held]
    return plan


# -- poses and channels from the F-curves -------------------------------------------------


def _bone_path(name: str, channel: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(name)}"].{channel}'


def curve_channels(
    owner: Callable[[int], bpy.types.PoseBone | bpy.types.Object],
    fcurves: dict,
    paths: Sequence[Callable[[str], str]],
    times: np.ndarray,
) -> dict[str, np.ndarray]:
    """Channel name -> (F, n, width) float32 values of n channel owners (pose
    bones or objects, ``owner(j)`` the j-th) at ``times``: their F-curves'
    where animated (``paths(j, channel)`` the data path), else the property."""
    n = len(paths)
    out = {}
    wanted = []
    for k, width in TRANSFORMS.items():
        values = np.empty((len(times), n, width), np.float32)
        for j in range(n):
            values[:, j] = np.array(getattr(owner(j), k), np.float32)
            for i in range(width):
                fcurve = fcurves.get((paths[j](k), i))
                if fcurve is not None:
                    wanted.append((values, j, i, fcurve))
        out[k] = values
    if wanted:
        evaluated = evaluate_curves(read_curves([w[3] for w in wanted]), times)
        for (values, j, i, _), row in zip(wanted, evaluated, strict=True):
            values[:, j, i] = row
    return out


def _channels_of(values: dict, columns: Sequence[int], rotation_mode: str) -> Channels:
    """Kernel ``Channels`` (F, m, width) of the owners ``columns`` in ``values``."""
    rotation = values[rotation_path(rotation_mode)][:, columns].astype(float)
    return Channels(
        values["location"][:, columns].astype(float),
        rotation,
        values["scale"][:, columns].astype(float),
        rotation_mode,
    )


def rests_with_offsets(ob: bpy.types.Object, names: Sequence[str]) -> list[BoneRest]:
    """The kernel's rest data of the named bones (parents among ``names``),
    their offsets from their parents computed in one batch."""
    rests = bone_rests(ob, names)
    children = [j for j, rest in enumerate(rests) if rest.parent >= 0]
    if children:
        parents = np.array([rests[rests[j].parent].matrix_local for j in children])
        locals_ = np.array([rests[j].matrix_local for j in children])
        for j, offset in zip(children, affine_inverse(parents) @ locals_, strict=True):
            rests[j] = replace(rests[j], offset=offset)
    return rests


def bone_bases(
    ob: bpy.types.Object, names: Sequence[str], values: dict, members: Sequence[int]
) -> np.ndarray:
    """(F, m, 4, 4) ``matrix_basis`` of bones ``members`` (indices into
    ``names``) from their channels (F, n, width); a connected bone's location
    moves nothing (Blender ignores it)."""
    frames = next(iter(values.values())).shape[0]
    out = np.empty((frames, len(members), 4, 4))
    modes = [ob.pose.bones[names[m]].rotation_mode for m in members]
    for mode in dict.fromkeys(modes):
        chosen = [j for j, m in enumerate(modes) if m == mode]
        columns = [members[j] for j in chosen]
        channels = _channels_of(values, columns, mode)
        connected = np.array([ob.data.bones[names[c]].use_connect for c in columns])
        channels.location[:, connected] = 0.0
        out[:, chosen] = compose_basis(channels)
    return out


#: Largest cosine between a matrix's axes that counts as no shear (float32
#: poses are orthogonal to about 1e-7).
SHEAR_COSINE = 1e-6


def _sheared(matrices: np.ndarray) -> np.ndarray:
    """(..., ) whether (..., 4, 4) matrices' axes are not perpendicular, at any frame."""
    axes = matrices[..., :3, :3]
    lengths = np.linalg.norm(axes, axis=-2)
    unit = axes / np.where(lengths > 0, lengths, 1.0)[..., None, :]
    gram = np.swapaxes(unit, -1, -2) @ unit
    off = np.abs(gram - np.eye(3) * gram).max(axis=(-2, -1))
    return (off > SHEAR_COSINE).any(axis=0)


def _shear_problems(
    ob: bpy.types.Object,
    names: Sequence[str],
    members: Sequence[int],
    poses: np.ndarray,
    rotscale: np.ndarray,
) -> dict[str, str]:
    """Bones among ``members`` whose inherit setting removes shear from a
    sheared matrix (Blender orthogonalizes it; the kernel's parent transform
    takes its axes as they are): bone -> why."""
    out = {}
    parent_sheared = _sheared(poses[:, _parents(ob, names, members)])
    product_sheared = _sheared(rotscale)
    for j, m in enumerate(members):
        bone = ob.data.bones[names[m]]
        mode = bone.inherit_scale
        if bone.parent is None or mode in ("FULL", "NONE_LEGACY"):
            continue
        inherit = bone.use_inherit_rotation
        if mode == "FIX_SHEAR":  # its product is orthogonalized; a hinge's scale fixed
            sheared = product_sheared[j] or (not inherit and parent_sheared[j])
        else:  # ALIGNED (either way), NONE and AVERAGE orthogonalize the parent
            sheared = parent_sheared[j] and (inherit or mode == "ALIGNED")
        if sheared:
            out[names[m]] = f"{names[m]} inherits scale {mode} from a sheared parent"
    return out


def _parents(ob: bpy.types.Object, names: Sequence[str], members: Sequence[int]) -> list[int]:
    index = {n: i for i, n in enumerate(names)}
    return [index.get(getattr(ob.data.bones[names[m]].parent, "name", ""), m) for m in members]


def curve_poses(
    ob: bpy.types.Object, names: Sequence[str], curves: set, poses: np.ndarray, values: dict
) -> dict[str, str]:
    """Fill ``poses`` (F, n, 4, 4), armature space, of the bones ``curves``
    among ``names`` (parents first) from their channels ``values`` (F, n,
    width) below their parents' poses (already in ``poses`` where not among
    ``curves``), one hierarchy level at a time. Returns the bones whose poses
    this cannot give (bone -> why): shear an inherit setting removes."""
    rests = rests_with_offsets(ob, names)
    depth = {}
    for j, name in enumerate(names):
        if name in curves:
            parent = rests[j].parent
            depth[j] = depth[parent] + 1 if parent in depth else 0
    problems = {}
    for level in sorted(set(depth.values())):
        members = [j for j, d in depth.items() if d == level]
        group = BoneGroup.of(rests, members)
        transform = group.transforms(poses, poses.shape[0])
        problems.update(_shear_problems(ob, names, members, poses, transform.rotscale))
        poses[:, members] = basis_to_pose(transform, bone_bases(ob, names, values, members))
    return problems


@dataclass
class Chain:
    """The F-curve side of one armature's capture: its held bones (read once)
    and the bones below them (from their F-curves), parents first.

    Attributes:
        names: the bones (n). pose: (F, n, 4, 4) armature space, float32 values.
        values: channel -> (F, n, width) float32 channels.
        sheared: bones whose poses could not be given (bone -> why).
    """

    names: list[str]
    pose: np.ndarray
    values: dict
    sheared: dict

    @classmethod
    def of(
        cls, ob: bpy.types.Object, plan: ArmaturePlan, held_reader: object | None, times: np.ndarray
    ) -> Chain:
        """The chain of ``plan``'s F-curve and held bones at ``times``;
        ``held_reader`` the one-frame reader of its held bones."""
        wanted = set(plan.curves) | set(plan.held)
        names = [b.name for b in ob.data.bones if b.name in wanted]
        curves = [b for b in names if b in set(plan.curves)]
        f = len(times)
        values = {k: np.empty((f, len(names), w), np.float32) for k, w in TRANSFORMS.items()}
        if curves:
            evaluated = curve_channels(
                lambda j: ob.pose.bones[curves[j]],
                action_fcurves(ob),
                [lambda k, n=n: _bone_path(n, k) for n in curves],
                times,
            )
            columns = [names.index(n) for n in curves]
            for k in TRANSFORMS:
                values[k][:, columns] = evaluated[k]
        pose = np.zeros((f, len(names), 4, 4))
        for j, name in enumerate(names):
            if name in set(plan.held):
                i = held_reader.index[name]
                pose[:, j] = held_reader.pose_of(i)[0]
                for k, w in TRANSFORMS.items():
                    values[k][:, j] = held_reader.channels[k][0, i * w : (i + 1) * w]
        sheared = curve_poses(ob, names, set(curves), pose, values)
        return cls(names, f32(pose), values, sheared)


# -- object controls -------------------------------------------------------------------------


def object_problem(ob: bpy.types.Object, scene: bpy.types.Scene) -> str | None:
    """Why object control ``ob``'s world matrices are not its F-curves' alone, or None."""
    if scene.render.frame_map_old != scene.render.frame_map_new:
        return "time remapping"
    if any(c.enabled for c in ob.constraints):
        return "constraint on the object"
    problem = _animdata_problem(ob)
    if problem:
        return problem
    adt = ob.animation_data
    if adt is not None and any(d.data_path in _OBJECT_TRANSFORMS for d in adt.drivers):
        return "driven transform"
    for (path, _), fcurve in action_fcurves(ob).items():
        if path in TRANSFORMS:
            problem = unmodeled(fcurve)
            if problem:
                return problem
        elif path in _OBJECT_TRANSFORMS:
            return f"{path} animated"
    if ob.parent is not None and not (ob.parent_type == "OBJECT" and static_object(ob.parent)):
        return "its parent moves"
    return None


def _delta_rotation(ob: bpy.types.Object) -> np.ndarray:
    """(3, 3) the object's (constant) delta rotation, as Blender composes it."""
    mode = ob.rotation_mode
    if mode == "QUATERNION":
        return rotation_matrices(np.array([ob.delta_rotation_quaternion], float), mode)[0]
    if mode == "AXIS_ANGLE":
        return np.eye(3)  # no delta axis-angle is exposed: Blender's default is none
    return rotation_matrices(np.array([ob.delta_rotation_euler], float), mode)[0]


def object_from_curves(
    ob: bpy.types.Object, times: np.ndarray, depsgraph: bpy.types.Depsgraph
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """World (F, 4, 4), ``matrix_basis`` (F, 4, 4) and channels (F, width) of
    object control ``ob`` at ``times`` from its F-curves (``object_problem``
    None), rounded to float32 as Blender holds them; its static parent's world
    matrix as ``depsgraph`` evaluates it."""
    values = curve_channels(lambda j: ob, action_fcurves(ob), [lambda k: k], times)
    channels = _channels_of(values, [0], ob.rotation_mode)
    channels.location += np.array(ob.delta_location, float)
    channels.scale *= np.array(ob.delta_scale, float)
    basis = compose_basis(channels)[:, 0]
    basis[:, :3, :3] = _delta_rotation(ob) @ basis[:, :3, :3]
    if ob.parent is not None:
        parent_world = ob.parent.evaluated_get(depsgraph).matrix_world
        parent = np.array(parent_world, float) @ np.array(ob.matrix_parent_inverse)
        world = parent @ basis
    else:
        world = basis
    rounded = {k: v[:, 0].astype(float) for k, v in values.items()}
    return f32(world), f32(basis), rounded


def f32(values: np.ndarray) -> np.ndarray:
    """Float64 values rounded to float32, as ``foreach_get`` reads them."""
    return values.astype(np.float32).astype(float)
