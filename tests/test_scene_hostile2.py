"""A hostile tester's operator and session findings, mended: bad input gets a
clear one-line message and changes nothing; a report claims only what was
written. Small scenes: the walk clip's hips over 40 frames."""

import numpy as np
import pytest
from conftest import PRESET, WALK

pytestmark = pytest.mark.blender

FRAMES = (1, 40)


def _rig(bpy):
    bpy.ops.import_anim.bvh(filepath=str(WALK), update_scene_fps=True)
    rig = bpy.context.active_object
    rig.name = "Rig"
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = FRAMES
    bpy.ops.object.mode_set(mode="OBJECT")
    return rig


def _lattice(bpy, **options):
    before = {ob.name for ob in bpy.data.objects}
    result = bpy.ops.spacewarp.build_lattice(controls="Rig:Hips", **options)
    assert result == {"FINISHED"}
    (name,) = {ob.name for ob in bpy.data.objects} - before
    return bpy.data.objects[name]


def _points(lattice):
    flat = np.empty(len(lattice.data.points) * 3, dtype=np.float32)
    lattice.data.points.foreach_get("co_deform", flat)
    return flat


def _stretch(lattice, factor=1.3):
    """Widen the lattice's points along x: a smooth warp with no fold."""
    flat = _points(lattice).reshape(-1, 3)
    flat[:, 0] *= factor
    lattice.data.points.foreach_set("co_deform", flat.ravel())
    lattice.data.update_tag()


def action_fcurves(action):
    """Every F-curve of a (slotted) action."""
    return [
        fcurve
        for layer in action.layers
        for strip in layer.strips
        for bag in strip.channelbags
        for fcurve in bag.fcurves
    ]


def _keys(bpy):
    """Every key of every action, as one array (a fingerprint of the animation)."""
    out = []
    for action in sorted(bpy.data.actions, key=lambda a: a.name):
        for fcurve in action_fcurves(action):
            co = np.empty(2 * len(fcurve.keyframe_points), np.float32)
            fcurve.keyframe_points.foreach_get("co", co)
            out.append(co)
    return np.concatenate(out) if out else np.empty(0)


def test_a_lattice_flattened_to_a_plane_is_refused_before_anything_is_written(empty_scene):
    import bpy

    from spacewarp_addon.kernel.errors import InputError
    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.session import bake

    _rig(bpy)
    lattice = _lattice(bpy)
    flat = _points(lattice).reshape(-1, 3)
    flat[:, 2] = 0.0  # every point on one plane: no cell keeps any depth
    lattice.data.points.foreach_set("co_deform", flat.ravel())
    lattice.data.update_tag()
    keys, actions = _keys(bpy), set(bpy.data.actions.keys())
    with pytest.raises(RuntimeError, match=r"every cell of '.*' is folded or flat.*move"):
        bpy.ops.spacewarp.bake(lattice=lattice.name)
    with pytest.raises(InputError, match="folded or flat"):
        bake(bpy.context, lattice, BakeSettings())
    assert set(bpy.data.actions.keys()) == actions  # no source copy made
    assert np.array_equal(_keys(bpy), keys)
    assert not len(lattice.spacewarp.sources)
    # Folding one cell is still only a warning: the bake runs.
    flat[:, 2] = _points(_lattice(bpy)).reshape(-1, 3)[:, 2]
    flat[0, 2] += 2.0  # a corner pushed through its cell
    lattice.data.points.foreach_set("co_deform", flat.ravel())
    lattice.data.update_tag()
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}


def _preset_lattice(bpy):
    from spacewarp_addon.kernel.preset import Preset
    from spacewarp_addon.scene.lattice.presets import apply_preset

    preset = Preset.from_json(PRESET.read_text())
    lattice = _lattice(bpy, resolution=preset.resolution)
    apply_preset(lattice, preset)
    return lattice


def test_locked_bones_are_named_as_why_nothing_was_baked(empty_scene):
    import bpy

    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.session import bake

    rig = _rig(bpy)
    lattice = _preset_lattice(bpy)
    for bone in rig.pose.bones:
        bone.lock_location = bone.lock_rotation = (True,) * 3
        bone.lock_rotation_w = True
    keys = _keys(bpy)
    report = bake(bpy.context, lattice, BakeSettings())
    summary = report.summary()
    assert not any(c.channels_written for c in report.controls)
    assert "the controls are locked: Rig:Hips (location partly locked" in summary
    assert "nothing was baked" in summary
    assert "lowered" not in summary and "less than the tolerances" not in summary
    assert np.array_equal(_keys(bpy), keys)


def test_a_root_whose_fcurves_are_locked_is_not_reported_lowered(empty_scene):
    import bpy

    from conftest import batch_module

    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.session import bake

    rig = _rig(bpy)
    lattice = _preset_lattice(bpy)
    for fcurve in action_fcurves(rig.animation_data.action):
        fcurve.lock = fcurve.data_path.startswith('pose.bones["Hips"]')
    report = bake(bpy.context, lattice, BakeSettings())
    assert report.plants is not None and report.plants.max_lowering  # lowered, but not written
    hips = next(c for c in report.controls if c.label == "Rig:Hips")
    assert not hips.channels_written
    assert "lowered" not in report.summary()
    refs = [ControlRef("Rig", "Hips")]
    phrases = [text for text, _ in batch_module().findings(lattice, report, refs, FRAMES, None)]
    assert not any("lowered" in text for text in phrases), phrases


@pytest.mark.parametrize("feet", ["Rig:Nope*", ":::", "Nope*"])
def test_build_refuses_a_feet_glob_that_matches_no_bone(empty_scene, feet):
    import bpy

    _rig(bpy)
    objects = set(bpy.data.objects.keys())
    with pytest.raises(RuntimeError, match=r"Feet '.*': no bone of 'Rig' matches '.*'"):
        bpy.ops.spacewarp.build_lattice(controls="Rig:Hips", feet=feet)
    assert set(bpy.data.objects.keys()) == objects
    assert _lattice(bpy, feet="Rig:*Foot").spacewarp.feet == "Rig:*Foot"


def test_a_second_revert_has_nothing_to_revert(empty_scene):
    import bpy

    _rig(bpy)
    lattice = _lattice(bpy)
    _stretch(lattice)
    source = _keys(bpy)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    reverted = _keys(bpy)
    with pytest.raises(RuntimeError, match="nothing to revert"):
        bpy.ops.spacewarp.revert(lattice=lattice.name)
    assert np.array_equal(_keys(bpy), reverted)
    assert len(source)
    # A new bake has something to give back again.
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}


def test_a_reversed_contact_is_swapped_and_said_so(empty_scene, capfd):
    import bpy

    from spacewarp_addon.scene.feet.plants import plant_setup_of, stored_contacts

    _rig(bpy)
    lattice = _lattice(bpy)
    bpy.context.view_layer.objects.active = lattice
    foot = plant_setup_of(lattice).feet[0]
    capfd.readouterr()
    assert bpy.ops.spacewarp.add_contact(foot=foot, start=30, end=10) == {"FINISHED"}
    out = capfd.readouterr().out
    assert stored_contacts(lattice.spacewarp)[-1].start == 10
    assert stored_contacts(lattice.spacewarp)[-1].end == 30
    assert f"Added a contact of {foot} from 10 to 30 (Start was after End: swapped them)" in out


def test_failed_variations_leave_the_lattice_points_bit_for_bit(empty_scene):
    import bpy

    _rig(bpy)
    lattice = _lattice(bpy)
    _stretch(lattice, 1.0000001)  # points off the float32 rest grid's round-off
    points, keys = _points(lattice), _keys(bpy)
    with pytest.raises(RuntimeError, match="variation 1: no draw"):
        bpy.ops.spacewarp.make_variations(lattice=lattice.name, count=2, amount=0.5)
    assert np.array_equal(_points(lattice), points)
    assert np.array_equal(_keys(bpy), keys)
