"""Contacts found whatever scales the character, in real Blender: the FAIR
zombie as imported, at object scale 0.01 with bones 100x, and under a root
bone scaled 0.01 with bones 100x (as FBX exports in centimetres come) finds
the same contacts."""

from pathlib import Path

import pytest

pytestmark = pytest.mark.blender

ZOMBIE = Path(__file__).resolve().parent / "data" / "fair_zombie_trim.bvh"
FRAMES = (2, 150)


def _contacts(bpy, bones=1.0, object_scale=1.0, root_scale=None):
    """The contacts found on the zombie imported with ``bones`` times its
    size, its object scaled ``object_scale``, and, given ``root_scale``, a new
    root bone above the hips scaled so in the pose: [(foot bone, start, end)]."""
    from spacewarp_addon.scene.blender.controls import ControlRef
    from spacewarp_addon.scene.feet.plants import stored_contacts
    from spacewarp_addon.scene.session import LatticeOptions, build_lattice

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(
        filepath=str(ZOMBIE),
        update_scene_fps=True,
        global_scale=bones,
        axis_up="Z",
        axis_forward="Y",
    )
    rig = bpy.context.active_object
    rig.scale = (object_scale,) * 3
    if root_scale is not None:
        bpy.ops.object.mode_set(mode="EDIT")
        root = rig.data.edit_bones.new("root")
        root.head, root.tail = (0.0, 0.0, 0.0), (0.0, 10.0, 0.0)  # rest: no turn
        rig.data.edit_bones["Hips"].parent = root
        bpy.ops.object.mode_set(mode="POSE")
        rig.pose.bones["root"].scale = (root_scale,) * 3
        bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.update()
    lattice = build_lattice(bpy.context, [ControlRef(rig.name, "Hips")], *FRAMES, LatticeOptions())
    return sorted(
        (c.foot.split(":")[1], c.start, c.end) for c in stored_contacts(lattice.spacewarp)
    )


def test_contacts_are_the_same_at_object_scale_0_01_with_bones_100x(addon):
    import bpy

    plain = _contacts(bpy)
    # A walk: several contacts per foot, not one over the whole range.
    for foot in ("LeftFoot", "RightFoot"):
        mine = [c for c in plain if c[0] == foot]
        assert len(mine) >= 2 and all(end - start < 100 for _, start, end in mine)
    assert _contacts(bpy, bones=100.0, object_scale=0.01) == plain


def test_contacts_are_the_same_under_a_root_bone_scaled_0_01_with_bones_100x(addon):
    import bpy

    assert _contacts(bpy, bones=100.0, root_scale=0.01) == _contacts(bpy)
