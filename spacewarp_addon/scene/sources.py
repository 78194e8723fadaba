"""The source actions a bake starts from, kept untouched, and restoring them exactly."""

from __future__ import annotations

import bpy

from bpy_extras import anim_utils

from .actions import read_keys, write_keys

SOURCE_SUFFIX = ".spacewarp_source"


def _channelbags(action):
    """{slot identifier: channelbag} of an action's first layer and strip."""
    out = {}
    for slot in action.slots:
        bag = anim_utils.action_get_channelbag_for_slot(action, slot)
        if bag is not None:
            out[slot.identifier] = bag
    return out


def copy_keys(source_bag, target_bag) -> None:
    """Make every F-curve of ``target_bag`` hold exactly the keys of its twin in
    ``source_bag``; F-curves the source does not have are removed."""
    for fcurve in list(target_bag.fcurves):
        twin = source_bag.fcurves.find(fcurve.data_path, index=fcurve.array_index)
        if twin is None:
            target_bag.fcurves.remove(fcurve)
        else:
            write_keys(fcurve, read_keys(twin))
    for twin in source_bag.fcurves:
        if target_bag.fcurves.find(twin.data_path, index=twin.array_index) is None:
            group = twin.group.name if twin.group else ""
            fcurve = target_bag.fcurves.new(
                twin.data_path, index=twin.array_index, group_name=group
            )
            write_keys(fcurve, read_keys(twin))


def ensure_sources(settings, objects) -> list:
    """Keep an untouched copy of each object's action on the first bake (with a
    fake user, listed in the lattice's settings). Returns the entries created now."""
    created = []
    known = {entry.target for entry in settings.sources}
    for ob in objects:
        if ob in known:
            continue
        entry = settings.sources.add()
        entry.target = ob
        adt = ob.animation_data
        if adt is not None and adt.action is not None:
            backup = adt.action.copy()
            backup.name = adt.action.name + SOURCE_SUFFIX
            backup.use_fake_user = True
            entry.source = backup
            entry.action = adt.action
        created.append(entry)
    return created


def restore_sources(settings) -> None:
    """Give every warped object's action back the keys of its source, exactly;
    an action the bake created is unassigned and removed."""
    for entry in settings.sources:
        ob = entry.target
        if ob is None:
            continue
        adt = ob.animation_data
        if entry.source is None:
            if adt is not None and adt.action is not None and adt.action.get("spacewarp_created"):
                action = adt.action
                adt.action = None
                bpy.data.actions.remove(action)
            continue
        if adt is None or adt.action is None:
            continue
        sources = _channelbags(entry.source)
        for identifier, bag in _channelbags(adt.action).items():
            if identifier in sources:
                copy_keys(sources[identifier], bag)


def forget_sources(settings, entries) -> None:
    """Remove source copies made by a bake that did not complete."""
    for entry in entries:
        if entry.source is not None:
            bpy.data.actions.remove(entry.source)
    keep = [e for e in settings.sources if all(e != x for x in entries)]
    pairs = [(e.target, e.source, e.action) for e in keep]
    settings.sources.clear()
    for target, source, action in pairs:
        entry = settings.sources.add()
        entry.target, entry.source, entry.action = target, source, action
