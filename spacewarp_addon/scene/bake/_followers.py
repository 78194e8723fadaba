"""Controls whose parents follow another control through constraints, solved
without a second evaluation of the rig.

A Rigify head hangs from MCH bones that Copy Rotation and Copy Transforms
(with influences between 0 and 1) carry with the torso and chest; an FK arm
from a shoulder that Copy Transforms its control. Where the constraints on
the way are ones ``capture.constraint_model`` follows, the parent's warped pose is
modeled from the warped controls' poses as Blender evaluates it; else, where
over the whole captured source the parent moves rigidly with exactly one
warped control (its pose in that control's space is constant), it is
predicted as that control's warped pose times the same constant. The
follower is then solved against it at once. The bake checks the prediction
on a few frames as Blender evaluates them, and runs the full correction pass
where it misses.

Spaces: armature (pose matrices). Shapes: (F, 4, 4) per bone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import bpy

import numpy as np

from ...kernel.rotation import affine_inverse, rotation_angle
from ..blender.controls import ControlRef
from ..capture.constraint_model import ChainModel, Unmodeled
from ..capture.samples import ArmatureSamples, SampleSet, bones_with_ancestors
from ..solve.warp import ControlSolution

#: A parent counts as moving rigidly with a control when its pose in that
#: control's space stays within this (matrix entries, scene units) over the source.
RIGID = 1e-5
#: Frames the prediction is checked on, as Blender evaluates them.
CHECK_FRAMES = 8


def _rigid_leader(arm: ArmatureSamples, parent: str, leaders: list[str]):
    """[(leader bone, constant (4, 4))] of the leaders the parent moves rigidly
    with over the source (several the source cannot tell apart: the caller
    checks that they agree after the warp)."""
    pose = arm.pose[:, arm.bones.index(parent)]
    found = []
    for leader in leaders:
        lead = arm.pose[:, arm.bones.index(leader)]
        offset = affine_inverse(lead) @ pose
        if np.abs(offset - offset[0]).max() <= RIGID:
            found.append((leader, offset[0]))
    return found


class _Prediction(NamedTuple):
    """The risky controls of one armature whose parents are predicted, and
    the parents' predicted poses (F, 4, 4), armature space, by bone name."""

    chosen: list[ControlRef]
    parents: dict[str, np.ndarray]


def predicted_followers(
    samples: SampleSet, solutions: dict, risky: list[ControlRef], tolerance: float
) -> tuple[SampleSet | None, list[ControlRef]]:
    """A sample set (as a correction capture would give) of the risky bone
    controls whose parents are predicted, and those controls; (None, []) when
    none is. ``solutions`` are the first solve's, by control."""
    predicted: list[ControlRef] = []
    armatures: dict[str, ArmatureSamples] = {}
    for name, arm in samples.armatures.items():
        ob = bpy.data.objects[name]
        mine = [r for r in risky if r.is_bone and r.object_name == name]
        leaders = [
            r.bone_name
            for r in samples.controls
            if r.is_bone and r.object_name == name and r not in risky
        ]
        if not mine or not leaders:
            continue
        prediction = _predicted_parents(ob, arm, mine, leaders, solutions, tolerance)
        if not prediction.chosen:
            continue
        armatures[name] = _follower_samples(ob, arm, prediction)
        predicted += prediction.chosen
    if not predicted:
        return None, []
    return SampleSet(samples.frames, predicted, armatures), predicted


def _predicted_parents(
    ob: bpy.types.Object,
    arm: ArmatureSamples,
    mine: Sequence[ControlRef],
    leaders: Sequence[str],
    solutions: dict,
    tolerance: float,
):
    """The ``_Prediction`` of the risky controls ``mine`` of one armature,
    whose warped controls are ``leaders`` (bone names)."""
    name = ob.name
    inverse_world = affine_inverse(arm.world)
    chosen, parents = [], {}
    model = new_poses = None
    for ref in mine:
        bone = ob.data.bones[ref.bone_name]
        if bone.parent is None or bone.parent.name not in arm.bones:
            continue
        # A risky control below another risky one: only the full pass knows.
        if any(p.name in {r.bone_name for r in mine} for p in bone.parent_recursive):
            continue
        if model is None:
            new_poses = {
                leader: inverse_world @ solutions[ControlRef(name, leader)].achieved
                for leader in leaders
            }
            model = ChainModel(ob, arm, new_poses)
        moved = _parent_pose(model, arm, bone.parent.name, new_poses, tolerance)
        if moved is not None:
            chosen.append(ref)
            parents[bone.parent.name] = moved
    return _Prediction(chosen, parents)


def _parent_pose(
    model: ChainModel, arm: ArmatureSamples, parent: str, new_poses: dict, tolerance: float
):
    """The warped pose (F, 4, 4) of ``parent``: the constraints on the way,
    modeled as Blender evaluates them; where they are not, the pose of the
    warped control the source shows it moving rigidly with (``new_poses``:
    the warped controls' poses by bone name). None where neither tells."""
    try:
        return model.pose(parent)
    except Unmodeled:
        pass
    candidates = _rigid_leader(arm, parent, list(new_poses))
    if not candidates:
        return None
    moved = [new_poses[leader] @ offset for leader, offset in candidates]
    # Several leaders the source cannot tell apart must agree after the warp.
    if any(np.abs(m[:, :3, 3] - moved[0][:, :3, 3]).max() > tolerance for m in moved):
        return None
    return moved[0]


def _follower_samples(
    ob: bpy.types.Object, arm: ArmatureSamples, prediction: _Prediction
) -> ArmatureSamples:
    """The samples of the predicted controls and their ancestors below their
    parents' predicted poses."""
    bones = bones_with_ancestors(ob, [r.bone_name for r in prediction.chosen])
    columns = [arm.bones.index(b) for b in bones]
    pose = arm.pose[:, columns].copy()
    for ref in prediction.chosen:
        parent = ob.data.bones[ref.bone_name].parent.name
        moved = prediction.parents[parent]
        # The follower on its source channels below the moved parent: the
        # pose a capture would show before its correction.
        here, above = bones.index(ref.bone_name), bones.index(parent)
        pose[:, here] = moved @ affine_inverse(pose[:, above]) @ pose[:, here]
    for parent, moved in prediction.parents.items():
        pose[:, bones.index(parent)] = moved
    channels = {k: v[:, columns].copy() for k, v in arm.channels.items()}
    return ArmatureSamples(arm.name, bones, arm.world, pose, channels)


def check_frames(frames: np.ndarray) -> np.ndarray:
    """A few frames spread over the range, its ends included."""
    picks = np.unique(np.linspace(0, len(frames) - 1, min(CHECK_FRAMES, len(frames))).round())
    return frames[picks.astype(int)]


def missed(
    solution: ControlSolution, rows: np.ndarray, actual: np.ndarray, tolerances: tuple[float, float]
) -> bool:
    """Whether the evaluated world matrices (K, 4, 4) at sample ``rows`` miss the
    solution's targets beyond the location or rotation tolerance."""
    target = solution.target[rows]
    position = np.linalg.norm(actual[:, :3, 3] - target[:, :3, 3], axis=1).max()
    return position > tolerances[0] or rotation_angle(actual, target).max() > tolerances[1]
