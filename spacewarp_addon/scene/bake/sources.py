"""The source actions a bake starts from, kept untouched, and restoring them exactly."""

from __future__ import annotations

from collections.abc import Sequence

import bpy

from bpy_extras.anim_utils import action_get_channelbag_for_slot

from ..blender import compat
from ..blender.actions import copy_cycles, read_keys, same_keys, write_keys
from ..blender.controls import ControlRef
from ._pose_values import control_names, pose_from_text, pose_to_text, put_back_pose, unkeyed_pose

SOURCE_SUFFIX = ".spacewarp_source"


def _channelbags(action: bpy.types.Action):
    """{slot identifier: channelbag} of an action's first layer and strip."""
    out = {}
    for slot in action.slots:
        bag = action_get_channelbag_for_slot(action, slot)
        if bag is not None:
            out[slot.identifier] = bag
    return out


def copy_keys(
    source_bag: bpy.types.ActionChannelbag, target_bag: bpy.types.ActionChannelbag
) -> None:
    """Make every F-curve of ``target_bag`` hold exactly the keys and Cycles
    modifiers of its twin in ``source_bag``; F-curves the source does not have
    are removed."""
    for fcurve in list(target_bag.fcurves):
        twin = source_bag.fcurves.find(fcurve.data_path, index=fcurve.array_index)
        if twin is None:
            target_bag.fcurves.remove(fcurve)
        else:
            keys = read_keys(twin)
            # Curves a bake did not write already hold the source's keys.
            if same_keys(fcurve, keys):
                fcurve.update()  # as a write would leave it (sorted, handles recalculated)
            else:
                write_keys(fcurve, keys, check_finite=False)
            copy_cycles(twin, fcurve)  # a bake may unroll a cycle
    for twin in source_bag.fcurves:
        if target_bag.fcurves.find(twin.data_path, index=twin.array_index) is None:
            group = twin.group.name if twin.group else ""
            fcurve = compat.ensure_fcurve(target_bag, twin.data_path, twin.array_index, group)
            write_keys(fcurve, read_keys(twin), check_finite=False)
            copy_cycles(twin, fcurve)


def ensure_sources(
    settings: bpy.types.PropertyGroup,
    objects: Sequence[bpy.types.Object],
    controls: Sequence[ControlRef] | None = None,
) -> int:
    """Keep an untouched copy of each object's action on the first bake (with a
    fake user, listed in the lattice's settings), and the values of the
    transform channels it does not key (of ``controls``, ControlRefs, the
    channels a bake writes; of every bone with None): what a revert puts back
    where a bake added curves. Returns how many entries were added now (at the
    end of ``settings.sources``)."""
    created = 0
    known = {entry.target for entry in settings.sources}
    for ob in objects:
        if ob in known:
            continue
        entry = settings.sources.add()
        entry.target = ob
        entry.pose = pose_to_text(unkeyed_pose(ob, control_names(controls, ob)))
        adt = ob.animation_data
        if adt is not None and adt.action is not None:
            backup = adt.action.copy()
            backup.name = adt.action.name + SOURCE_SUFFIX
            backup.use_fake_user = True
            entry.source = backup
            entry.action = adt.action
        created += 1
    return created


def restore_sources(settings: bpy.types.PropertyGroup, remove_created: bool = True) -> None:
    """Give every warped object's action back the keys of its source, exactly,
    and the channels the source does not key their values before the first
    bake. An action a bake created (the object had none) is unassigned and
    removed, or with ``remove_created`` False only emptied (a new bake writes
    into it)."""
    for entry in settings.sources:
        ob = entry.target
        if ob is None:
            continue
        _restore_keys(entry, ob, remove_created)
        put_back_pose(ob, pose_from_text(entry.pose))


def restore_poses(settings: bpy.types.PropertyGroup) -> None:
    """The channels the sources do not key back at their values before the
    first bake (after playing a baked copy, as variations do)."""
    for entry in settings.sources:
        if entry.target is not None:
            put_back_pose(entry.target, pose_from_text(entry.pose))


def _restore_keys(
    entry: bpy.types.PropertyGroup, ob: bpy.types.Object, remove_created: bool
) -> None:
    """One entry's object's active action back to its source's keys."""
    adt = ob.animation_data
    action = adt.action if adt is not None else None
    if entry.source is None:
        if action is not None and action.get("spacewarp_created"):
            if remove_created:
                adt.action = None
                bpy.data.actions.remove(action)
            else:
                for bag in _channelbags(action).values():
                    for fcurve in list(bag.fcurves):
                        bag.fcurves.remove(fcurve)
        return
    if action is None:
        return
    sources = _channelbags(entry.source)
    for identifier, bag in _channelbags(action).items():
        if identifier in sources:
            copy_keys(sources[identifier], bag)


def _same_keys(source: bpy.types.FCurve, target: bpy.types.FCurve) -> bool:
    """Whether ``target`` holds exactly the keys of ``source``, bit for bit, and
    neither has a Cycles modifier (``copy_cycles`` would make those again)."""
    if any(m.type == "CYCLES" for m in (*source.modifiers, *target.modifiers)):
        return False
    if len(source.keyframe_points) != len(target.keyframe_points):
        return False
    theirs = read_keys(target)
    return all(mine.tobytes() == theirs[name].tobytes() for name, mine in read_keys(source).items())


def _bag_in_place(
    source_bag: bpy.types.ActionChannelbag, target_bag: bpy.types.ActionChannelbag
) -> bool:
    """Whether ``copy_keys(source_bag, target_bag)`` would change nothing."""
    channels = {(f.data_path, f.array_index): f for f in source_bag.fcurves}
    targets = {(f.data_path, f.array_index): f for f in target_bag.fcurves}
    if channels.keys() != targets.keys():
        return False
    return all(_same_keys(channels[c], targets[c]) for c in channels)


def sources_in_place(settings: bpy.types.PropertyGroup) -> bool:
    """Whether ``restore_sources(settings, remove_created=False)`` would change
    nothing now: every warped object's action already holds its source's keys
    (a variation's action copied from an untouched one). Costs about one
    restore; it lets many bakes from the same state skip theirs."""
    for entry in settings.sources:
        ob = entry.target
        action = ob.animation_data.action if ob is not None and ob.animation_data else None
        if action is None:
            continue
        if entry.source is None:
            if action.get("spacewarp_created") and any(
                len(bag.fcurves) for bag in _channelbags(action).values()
            ):
                return False
            continue
        sources = _channelbags(entry.source)
        for identifier, bag in _channelbags(action).items():
            if identifier in sources and not _bag_in_place(sources[identifier], bag):
                return False
    return True


def forget_sources(settings: bpy.types.PropertyGroup, count: int) -> None:
    """Remove the last ``count`` source entries and their copies: those a bake
    that did not complete made (``ensure_sources`` appends them)."""
    for _ in range(count):
        index = len(settings.sources) - 1
        source = settings.sources[index].source
        settings.sources.remove(index)
        if source is not None:
            bpy.data.actions.remove(source)


class ActionSnapshot:
    """The keys of objects' active actions as they are now, and the channels
    they do not key, to be put back exactly if what follows fails (a second
    bake keeps the first one)."""

    def __init__(
        self, objects: Sequence[bpy.types.Object], controls: Sequence[ControlRef] | None = None
    ):
        self._entries = []
        self._poses = [(ob, unkeyed_pose(ob, control_names(controls, ob))) for ob in objects]
        for ob in objects:
            adt = ob.animation_data
            action = adt.action if adt is not None else None
            copy = action.copy() if action is not None else None
            if copy is not None:
                copy.use_fake_user = False
            self._entries.append((ob, action, copy))

    def restore(self) -> None:
        """Every action's keys back as they were; actions made since removed."""
        for ob, action, copy in self._entries:
            adt = ob.animation_data
            current = adt.action if adt is not None else None
            if current is not None and current != action and current.get("spacewarp_created"):
                adt.action = None
                bpy.data.actions.remove(current)
            if action is None:
                continue
            kept = _channelbags(copy)
            for identifier, bag in _channelbags(action).items():
                if identifier in kept:
                    copy_keys(kept[identifier], bag)
                else:
                    for fcurve in list(bag.fcurves):
                        bag.fcurves.remove(fcurve)
        for ob, pose in self._poses:
            put_back_pose(ob, pose)

    def discard(self) -> None:
        """Drop the copies (after success, or after ``restore``)."""
        for _, _, copy in self._entries:
            if copy is not None:
                bpy.data.actions.remove(copy)
        self._entries = []
