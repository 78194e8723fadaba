"""Variations skip restoring their sources when the actions already hold them
(checked once per run): the same keys, bit for bit, as with the restore, and
the restore still runs where a bake left the active action warped."""

import numpy as np
import pytest

pytestmark = pytest.mark.blender


def _keys(action) -> dict:
    from bpy_extras.anim_utils import action_get_channelbag_for_slot

    from spacewarp_addon.scene.blender.actions import read_keys

    bag = action_get_channelbag_for_slot(action, action.slots[0])
    return {(fc.data_path, fc.array_index): read_keys(fc) for fc in bag.fcurves}


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for channel, keys in a.items():
        for name, values in keys.items():
            np.testing.assert_array_equal(values, b[channel][name], err_msg=f"{channel} {name}")


def _variations(bpy, lattice, tag):
    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.variations import make_variations

    made = make_variations(bpy.context, lattice, 2, seed=3, amount=0.05, settings=BakeSettings())
    keys = [_keys(bpy.data.actions[next(iter(v.actions.values()))]) for v in made]
    for v in made:
        bpy.data.actions[next(iter(v.actions.values()))].name += tag
    return keys


def test_variations_from_sources_in_place_equal_those_restored_first(empty_scene, monkeypatch):
    import bpy

    from scenes import bend_lattice, build_spacewarp, chain_armature

    from spacewarp_addon.scene import session, variations
    from spacewarp_addon.scene.bake import sources
    from spacewarp_addon.scene.bake.curves import BakeSettings

    rig = chain_armature(bpy, "rig", np.random.default_rng(4), keys=(1, 9, 17, 25))
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 25
    lattice = build_spacewarp(bpy, ["bone0", "bone2"])
    source = _keys(rig.animation_data.action)

    restores = []
    original_restore = session.restore_sources
    monkeypatch.setattr(
        session, "restore_sources", lambda *a, **k: restores.append(1) or original_restore(*a, **k)
    )
    in_place = _variations(bpy, lattice, ".a")
    assert not restores  # the untouched source needed none
    _assert_same(_keys(rig.animation_data.action), source)

    # Forced to restore first: the same keys.
    monkeypatch.setattr(variations, "sources_in_place", lambda settings: False)
    restored = _variations(bpy, lattice, ".b")
    assert len(restores) == 2
    for a, b in zip(in_place, restored, strict=True):
        _assert_same(a, b)
    monkeypatch.undo()

    # A bake leaves the active action warped: not in place, so each variation
    # restores its source first, and they come out the same again.
    bend_lattice(lattice, np.random.default_rng(1))
    session.bake(bpy.context, lattice, BakeSettings())
    assert not sources.sources_in_place(lattice.spacewarp)
    after_bake = _variations(bpy, lattice, ".c")
    for a, b in zip(in_place, after_bake, strict=True):
        _assert_same(a, b)
    assert sources.sources_in_place(lattice.spacewarp) is False
