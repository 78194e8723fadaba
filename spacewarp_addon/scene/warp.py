"""From captured samples and a lattice object to each control's new channels.

For every frame: warp each control's original world matrix (kernel), bring the
new world matrix into the control's own space through its parent (parents first,
each following its parent's warped pose), decompose it into the control's
channels in its own rotation mode with continuity, and keep locked, driven and
connected channels as they were.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy

import numpy as np

from ..kernel import Lattice, warp_matrices
from ..kernel.channels import (
    BoneRest,
    Channels,
    compose_basis,
    decompose_basis,
    decompose_many,
    solve_chain,
    with_offsets,
)
from ..kernel.rotation import EULER_ORDERS, affine_inverse
from .actions import driven_paths
from .capture import SampleSet, evaluating_only
from .controls import ControlRef
from .lattice_object import is_animated, kernel_lattice

ROTATION_PATHS = {
    "QUATERNION": "rotation_quaternion",
    "AXIS_ANGLE": "rotation_axis_angle",
}


def rotation_path(rotation_mode: str) -> str:
    return ROTATION_PATHS.get(rotation_mode, "rotation_euler")


@dataclass
class ControlSolution:
    """The warped channels of one control over F frames.

    Attributes:
        channels: the channels to key (locked, driven and connected channels
            keep their original values).
        original: the captured channels.
        writable: channel path -> (width,) bool, which components may be keyed.
        target: (F, 4, 4) the warped world matrices.
        achieved: (F, 4, 4) the world matrices the channels give.
        notes: why a control cannot reach its target (locks, constraints, ...).
    """

    ref: ControlRef
    channels: Channels
    original: Channels
    writable: dict[str, np.ndarray]
    target: np.ndarray
    achieved: np.ndarray
    notes: list[str] = field(default_factory=list)

    @property
    def position_error(self) -> np.ndarray:
        """(F,) world distance between achieved and target positions."""
        return np.linalg.norm(self.achieved[:, :3, 3] - self.target[:, :3, 3], axis=1)

    @property
    def rotation_error(self) -> np.ndarray:
        """(F,) degrees between achieved and target orientations."""
        return rotation_angle_between(self.achieved, self.target)


@dataclass
class WarpSolution:
    """Everything a bake writes, and what the report says."""

    samples: SampleSet
    controls: list[ControlSolution]
    folded: np.ndarray  # (F, C)
    outside_distance: np.ndarray  # (F, C)
    diagonal: float


def rotation_angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F,) angle in degrees between the orientations of (F, 4, 4) matrices."""

    def unit(m):
        r = m[:, :3, :3]
        return r / np.linalg.norm(r, axis=1)[:, None, :]

    relative = unit(a).transpose(0, 2, 1) @ unit(b)
    cos = (np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


#: Axis whose deformed direction orthogonalization keeps, per ``orthogonalize``
#: setting (None: the nearest rotation).
KEEP_AXIS = {"POLAR": None, "KEEP_X": 0, "KEEP_Y": 1, "KEEP_Z": 2}


def lattices_at(context, lattice_object, frames, **options) -> list[Lattice]:
    """The kernel lattice as Blender evaluates it at each of ``frames``; a single
    one when the lattice is not animated."""
    if not is_animated(lattice_object):
        return [kernel_lattice(lattice_object, context.evaluated_depsgraph_get(), **options)]
    scene = context.scene
    out = []
    with evaluating_only(scene, [lattice_object]):
        for frame in frames:
            whole = int(np.floor(frame))
            scene.frame_set(whole, subframe=float(frame - whole))
            out.append(kernel_lattice(lattice_object, context.evaluated_depsgraph_get(), **options))
    return out


def warp_targets(lattices: list[Lattice], world: np.ndarray, keep_axis=None):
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


def _locks(owner, rotation_mode: str, connected: bool, driven: set, prefix: str):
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


def _settled(wanted: Channels, original: Channels, writable) -> Channels:
    """``wanted`` with every component that may not be written set back to
    ``original``. Channels are (..., width); ``writable`` maps each channel path
    to a (..., width) mask broadcast over the leading frames axis."""
    path = rotation_path(wanted.rotation_mode)

    def pick(name, new, old):
        return np.where(writable[name], new, old)

    return Channels(
        pick("location", wanted.location, original.location),
        pick(path, wanted.rotation, original.rotation),
        pick("scale", wanted.scale, original.scale),
        wanted.rotation_mode,
    )


def _shifted(original: Channels, wanted: Channels, base: Channels) -> Channels:
    """The ``wanted`` channels written the way ``original`` was; all (..., width).

    ``base`` is what the same conversion gives for the unwarped motion. Location,
    scale and Euler angles move by the change from ``base`` to ``wanted``: the
    float32 round-off of the capture cancels out (an undeformed lattice changes no
    value at all) and every frame keeps the original's own turns of 360 degrees.
    Quaternions and axis-angles are the wanted rotation, continuous from frame to
    frame from the original's first frame (its hemisphere, its axis side), with
    the original's length (Blender normalizes them, and an interpolated original
    is slightly shorter between keys).
    """
    rotation = original.rotation + (wanted.rotation - base.rotation)
    mode = original.rotation_mode
    if mode == "QUATERNION":
        length = np.linalg.norm(original.rotation, axis=-1)
        rotation = wanted.rotation * length[..., None]
    elif mode == "AXIS_ANGLE":
        length = np.linalg.norm(original.rotation[..., 1:], axis=-1)
        rotation = np.concatenate(
            [wanted.rotation[..., :1], wanted.rotation[..., 1:] * length[..., None]], axis=-1
        )
    return Channels(
        original.location + (wanted.location - base.location),
        rotation,
        original.scale + (wanted.scale - base.scale),
        mode,
    )


def _notes(writable, owner, connected: bool, driven_any: bool) -> list[str]:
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


def _bone_rests(ob, names) -> list[BoneRest]:
    bones = ob.data.bones
    index = {n: i for i, n in enumerate(names)}
    rests = []
    for name in names:
        bone = bones[name]
        parent = index.get(bone.parent.name, -1) if bone.parent else -1
        rests.append(
            BoneRest(
                np.array(bone.matrix_local, dtype=float),
                parent,
                bone.use_inherit_rotation,
                bone.inherit_scale,
                bone.use_local_location,
            )
        )
    return rests


def _sliced(channels: Channels, frames) -> Channels:
    return Channels(
        channels.location[frames],
        channels.rotation[frames],
        channels.scale[frames],
        channels.rotation_mode,
    )


def _stacked(channels: list[Channels]) -> Channels:
    """n channel sets (F, width) as one (F, n, width)."""
    return Channels(
        np.stack([c.location for c in channels], axis=1),
        np.stack([c.rotation for c in channels], axis=1),
        np.stack([c.scale for c in channels], axis=1),
        channels[0].rotation_mode,
    )


def _column(channels: Channels, j: int) -> Channels:
    return Channels(
        channels.location[:, j],
        channels.rotation[:, j],
        channels.scale[:, j],
        channels.rotation_mode,
    )


class Solver:
    """Turns target world matrices of a sample set's controls into channels.

    Everything that depends only on the captured motion (rest data, locks, the
    baseline conversion of the captured poses) is prepared once, so solving for
    new targets (a lattice edit, one frame of a live preview) costs only the
    chain through the warped poses, solved a hierarchy level at a time for all
    controls of a level at once.
    """

    def __init__(self, samples: SampleSet):
        self.samples = samples
        self.column = {ref: c for c, ref in enumerate(samples.controls)}
        self.armatures = {}
        self._groups = {}
        self._plans = {}
        # Originals sliced at the frames of the latest solve: a live preview
        # solves the same frame again at every edit.
        self._slices_frames = None
        self._slices = {}
        for name, arm in samples.armatures.items():
            ob = bpy.data.objects[name]
            rests = with_offsets(_bone_rests(ob, arm.bones))
            driven = driven_paths(ob)
            meta = {}
            for ref in samples.controls:
                if ref.object_name != name:
                    continue
                b = arm.bones.index(ref.bone_name)
                pb = ob.pose.bones[ref.bone_name]
                original = _captured_channels(
                    {k: v[:, b] for k, v in arm.channels.items()}, pb.rotation_mode
                )
                prefix = f'pose.bones["{bpy.utils.escape_identifier(pb.name)}"].'
                connected = pb.bone.use_connect and pb.bone.parent is not None
                writable = _locks(pb, pb.rotation_mode, connected, driven, prefix)
                driven_any = any(p.startswith(prefix) for p, _ in driven)
                notes = _notes(writable, pb, connected, driven_any)
                free = all(mask.all() for mask in writable.values())
                meta[b] = (ref, pb.rotation_mode, original, writable, notes, free)
            # Baseline: the captured poses through the same conversion.
            _, base_basis = solve_chain(rests, arm.pose, {b: arm.pose[:, b] for b in meta})
            base = {}
            for mode in {m[1] for m in meta.values()}:
                bones = [b for b, m in meta.items() if m[1] == mode]
                reference = np.array([meta[b][2].rotation[0] for b in bones])
                many = decompose_many(base_basis[:, bones], mode, reference)
                base.update({b: _column(many, j) for j, b in enumerate(bones)})
            self.armatures[name] = (arm, rests, meta, base, affine_inverse(arm.world))

    def _group(self, meta, base, bones: tuple):
        """Stacked originals and baselines (F, n, width) and writable masks of a
        group of controls, built once per group."""
        key = (id(meta), bones)
        cached = self._groups.get(key)
        if cached is None:
            masks = {
                path: np.stack([meta[b][3][path] for b in bones]) for path in meta[bones[0]][3]
            }
            cached = (
                _stacked([meta[b][2] for b in bones]),
                _stacked([base[b] for b in bones]),
                masks,
            )
            self._groups[key] = cached
        return cached

    def _slice(self, key, channels: Channels, frames, frames_key) -> Channels:
        """``channels`` at ``frames``, kept while the solves are at the same frames."""
        if frames_key != self._slices_frames:
            self._slices_frames, self._slices = frames_key, {}
        sliced = self._slices.get(key)
        if sliced is None:
            sliced = self._slices[key] = _sliced(channels, frames)
        return sliced

    def solve(self, targets: np.ndarray, frames=None) -> list[ControlSolution]:
        """Channels for targets (F', C, 4, 4) at ``frames`` (indices into the sample
        frames, default all of them)."""
        frames = slice(None) if frames is None else np.asarray(frames)
        frames_key = "all" if isinstance(frames, slice) else tuple(frames.tolist())
        solutions: dict[ControlRef, ControlSolution] = {}
        for arm, rests, meta, base, arm_inverse in self.armatures.values():
            pose = arm.pose[frames]
            world = arm.world[frames]
            bones_in_order = list(meta)
            columns = [self.column[meta[b][0]] for b in bones_in_order]
            local = arm_inverse[frames][:, None] @ targets[:, columns]
            targets_by_bone = {b: local[:, j] for j, b in enumerate(bones_in_order)}
            settled = {}

            def convert(bones, wanted, meta=meta, base=base, out=settled):
                """Channels (and settled bases) of ``bones`` from their wanted bases."""
                result = np.empty_like(wanted)
                for mode in {meta[b][1] for b in bones}:
                    cols = [j for j, b in enumerate(bones) if meta[b][1] == mode]
                    group = tuple(bones[j] for j in cols)
                    original, base_group, masks = self._group(meta, base, group)
                    original = self._slice(
                        ("original", id(meta), group), original, frames, frames_key
                    )
                    base_group = self._slice(
                        ("base", id(meta), group), base_group, frames, frames_key
                    )
                    # Euler: each frame on the animator's own branch first.
                    reference = original.rotation if mode in EULER_ORDERS else original.rotation[0]
                    new = decompose_many(wanted[:, cols], mode, reference)
                    shifted = _shifted(original, new, base_group)
                    final = _settled(shifted, original, masks)
                    result[:, cols] = compose_basis(final)
                    for j, b in enumerate(group):
                        out[b] = _column(final, j)
                return result

            def settle(indices, wanted, meta=meta):
                # Only bones with channels they may not write change their pose
                # (their children must follow the settled one); the others are
                # converted all at once after the chain.
                limited = [j for j, b in enumerate(indices) if not meta[b][5]]
                if not limited:
                    return wanted
                result = wanted.copy()
                result[:, limited] = convert([indices[j] for j in limited], wanted[:, limited])
                return result

            plans = self._plans.setdefault((arm.name, frames_key), {})
            new_pose, wanted = solve_chain(rests, pose, targets_by_bone, settle, plans)
            free = [b for b in meta if meta[b][5]]
            if free:
                convert(free, wanted[:, free])
            posed_world = world[:, None] @ new_pose[:, list(meta)]
            for j, (b, (ref, _, original, writable, notes, _)) in enumerate(meta.items()):
                solutions[ref] = ControlSolution(
                    ref,
                    settled[b],
                    self._slice(("original", ref), original, frames, frames_key),
                    writable,
                    targets[:, self.column[ref]],
                    posed_world[:, j],
                    notes,
                )
        for ref in self.samples.controls:
            if not ref.is_bone:
                solutions[ref] = _solve_object(
                    ref, self.samples, targets, self.column, solutions, frames
                )
        return [solutions[ref] for ref in self.samples.controls]


def solve(samples: SampleSet, targets: np.ndarray) -> list[ControlSolution]:
    """Channels that bring every control to its target world matrix (F, C, 4, 4).

    The channels are the captured ones moved by the change the targets make:
    the conversion of the captured motion itself is the baseline.
    """
    return Solver(samples).solve(targets)


def _object_delta(ob):
    """(delta rotation (3, 3), delta location (3,), delta scale (3,)) of an object."""
    from ..kernel.channels import rotation_matrices

    mode = ob.rotation_mode
    if mode == "QUATERNION":
        rotation = rotation_matrices(np.array([ob.delta_rotation_quaternion]), "QUATERNION")[0]
    elif mode == "AXIS_ANGLE":
        rotation = np.eye(3)  # Blender exposes no delta axis-angle
    else:
        rotation = rotation_matrices(np.array([ob.delta_rotation_euler]), mode)[0]
    return rotation, np.array(ob.delta_location), np.array(ob.delta_scale)


def _strip_deltas(basis, d_rot, d_loc, d_scale):
    """matrix_basis = T(loc + dloc) @ D @ R @ S(scale * dscale): the part of the
    channels alone, T(loc) @ R @ S(scale)."""
    plain = basis.copy()
    plain[:, :3, :3] = d_rot.T @ basis[:, :3, :3] / d_scale[None, None, :]
    plain[:, :3, 3] -= d_loc
    return plain


def _solve_object(ref, samples, targets, column, solved, frames=slice(None)) -> ControlSolution:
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
    writable = _locks(ob, ob.rotation_mode, False, driven, "")
    start = original.rotation[0]
    wanted = decompose_basis(wanted_basis, ob.rotation_mode, start)
    base = decompose_basis(base_basis, ob.rotation_mode, start)
    settled = _settled(_shifted(original, wanted, base), original, writable)
    basis = compose_basis(settled)
    basis[:, :3, :3] = d_rot @ basis[:, :3, :3] * d_scale[None, None, :]
    basis[:, :3, 3] += d_loc
    transform_paths = {"location", rotation_path(ob.rotation_mode), "scale"}
    driven_any = any(p in transform_paths for p, _ in driven)
    notes = _notes(writable, ob, False, driven_any)
    return ControlSolution(ref, settled, original, writable, target, parent_space @ basis, notes)
