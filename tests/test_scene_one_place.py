"""Ideas written once (issue 21): where two copies of an idea disagreed, the one
answer they now share."""

import pytest

pytestmark = pytest.mark.blender


def _lattice_settings():
    import bpy

    lattice = bpy.data.objects.new("Lattice", bpy.data.lattices.new("Lattice"))
    bpy.context.scene.collection.objects.link(lattice)
    return lattice.spacewarp


@pytest.mark.parametrize("kind", ["pin", "contact"])
def test_pins_and_contacts_are_removed_alike(empty_scene, kind):
    """Removing the last item of either list leaves its active index at 0, as a
    list that never held anything (contacts went to -1)."""
    from spacewarp_addon.scene.feet.plants import add_contact, remove_contact
    from spacewarp_addon.scene.lattice.pins import remove_pin

    settings = _lattice_settings()
    items, active = (
        (settings.pins, "active_pin") if kind == "pin" else (settings.contacts, "active_contact")
    )
    remove = remove_pin if kind == "pin" else remove_contact
    for frame in (1, 10, 20):
        if kind == "pin":
            item = settings.pins.add()
            item.control, item.frame = "Cube", frame
        else:
            add_contact(settings, "Armature:foot", frame, frame + 5)
    setattr(settings, active, 1)
    assert remove(settings, 1) and len(items) == 2 and getattr(settings, active) == 1
    assert remove(settings, 1) and len(items) == 1 and getattr(settings, active) == 0
    assert not remove(settings, 5) and len(items) == 1  # no item 5: nothing changes
    assert remove(settings, 0) and not len(items)
    assert getattr(settings, active) == 0
    assert not remove(settings, 0)


def test_a_variations_warnings_are_found_as_the_lattices_own(empty_scene):
    """The batch's warnings of a variation's lattice are the lattice's own
    stretch, shrink, fold and outside warnings (the batch redid them, and listed
    the legs captured to keep the feet planted as if the user had chosen them)."""
    import sys

    import bpy

    import numpy as np
    from conftest import ROOT, WALK

    from spacewarp_addon.kernel import StretchThresholds
    from spacewarp_addon.scene.diagnostics.warnings import control_warnings
    from spacewarp_addon.scene.feet.plants import plant_setup_of
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

    sys.path.insert(0, str(ROOT / "scripts"))
    import spacewarp_batch

    bpy.ops.import_anim.bvh(filepath=str(WALK), update_scene_fps=True)
    rig = bpy.context.active_object
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 2, 31
    chosen = [f"{rig.name}:Hips", f"{rig.name}:LeftFoot"]
    assert bpy.ops.spacewarp.build_lattice(controls=";".join(chosen)) == {"FINISHED"}
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    assert plant_setup_of(lattice).added  # the legs, captured for planting
    rest = kernel_lattice(lattice)
    grid = rest.rest_points
    centre = grid.reshape(-1, 3).mean(axis=0)
    stretched = rest.with_displacements((grid - centre) * np.array([2.0, 0.0, 0.0]))

    found = spacewarp_batch._stretch_warnings(stretched, [], lattice)
    assert [(w["kind"], w["control"]) for w in found] == [("stretch", c) for c in chosen]
    write_points(lattice, stretched)
    own = control_warnings(bpy.context, lattice, StretchThresholds())
    assert found == [w for w in own if w["kind"] in ("stretch", "shrink", "fold", "outside")]


def _standing_by_its_object(bpy, path):
    """A BVH imported without the axis change, its bones Y-up as an FBX's are,
    stood up by its object's rotation (what Blender's FBX import does)."""
    import math

    bpy.ops.import_anim.bvh(filepath=str(path), axis_forward="Y", axis_up="Z")
    rig = bpy.context.active_object
    rig.rotation_euler = (math.pi / 2, 0.0, 0.0)
    bpy.context.view_layer.update()
    return rig


def test_bones_at_a_feet_level_are_found_where_the_object_stands_them(empty_scene):
    """Which bones are at a foot's level is judged in world space, as the legs
    are found (the foot-skate risks and the IK feet judged it along the
    armature's own Z: on a Y-up rig, the front of the character)."""
    import bpy

    from conftest import WALK

    from spacewarp_addon.scene.feet.legs import find_legs
    from spacewarp_addon.scene.feet.skate_bones import risk_bones

    bpy.ops.import_anim.bvh(filepath=str(WALK))
    upright = bpy.context.active_object
    expected = risk_bones(upright, ["Hips"])["fk"]
    assert sorted(r["bone"] for r in expected) == ["LeftToeBase", "RightToeBase"]
    rig = _standing_by_its_object(bpy, WALK)
    assert sorted(leg.foot for leg in find_legs(rig)) == ["LeftFoot", "RightFoot"]
    found = risk_bones(rig, ["Hips"])["fk"]
    assert sorted(r["bone"] for r in found) == ["LeftToeBase", "RightToeBase"]


def _y_up_limbs(bpy):
    """A Y-up armature (as an FBX's bones are) stood up by its object's
    rotation: a root, a leg and an arm, each with an IK constraint that reaches
    for a control hanging from the root (``foot_ik``, ``hand_ik``)."""
    import math

    data = bpy.data.armatures.new("Rig")
    rig = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    bones = {}
    for name, head, tail, parent in (
        ("root", (0, 0.9, 0), (0, 1.1, 0), None),
        ("spine", (0, 1.1, 0), (0, 1.7, 0), "root"),
        ("thigh", (0.1, 0.9, 0), (0.1, 0.5, 0.02), "root"),
        ("shin", (0.1, 0.5, 0.02), (0.1, 0.08, 0), "thigh"),
        ("upper_arm", (0.2, 1.5, 0), (0.45, 1.5, -0.02), "spine"),
        ("forearm", (0.45, 1.5, -0.02), (0.7, 1.5, 0), "upper_arm"),
        ("foot_ik", (0.1, 0.08, 0), (0.1, 0.0, 0.15), "root"),
        ("hand_ik", (0.7, 1.5, 0), (0.8, 1.5, 0), "root"),
    ):
        bone = bones[name] = data.edit_bones.new(name)
        bone.head, bone.tail = head, tail
        bone.parent = bones.get(parent)
    bpy.ops.object.mode_set(mode="OBJECT")
    for owner, target in (("shin", "foot_ik"), ("forearm", "hand_ik")):
        ik = rig.pose.bones[owner].constraints.new("IK")
        ik.target, ik.subtarget, ik.chain_count = rig, target, 2
    rig.rotation_euler = (math.pi / 2, 0.0, 0.0)
    bpy.context.view_layer.update()
    return rig


def test_ik_feet_are_the_chains_that_end_low_where_the_object_stands_them(empty_scene):
    """find_ik_feet keeps the IK chains that end at a foot's level in world
    space: the leg, not the arm (judged along the armature's own Z, both were)."""
    import bpy

    from spacewarp_addon.scene.feet.legs import find_ik_feet
    from spacewarp_addon.scene.feet.skate_bones import risk_bones

    rig = _y_up_limbs(bpy)
    controls = {"root", "foot_ik", "hand_ik"}
    assert [foot.control for foot in find_ik_feet(rig, controls)] == ["foot_ik"]
    # Both IK chains are over-reach risks, wherever they end.
    assert sorted(r["control"] for r in risk_bones(rig, controls)["ik"]) == ["foot_ik", "hand_ik"]


def test_the_ui_lists_draw_each_item_on_one_row(addon):
    """Pins and contacts share one draw_item: a row per item, filled by the
    list's own draw_row (what template_list calls, with a recording layout)."""
    import bpy

    from spacewarp_addon.ui.panels import _OneRowList

    class Row:
        def __init__(self):
            self.calls = []

        def label(self, text="", icon=""):
            self.calls.append(("label", text))

        def prop(self, item, name, text=None):
            self.calls.append(("prop", name))

        def operator(self, name, text="", icon=""):
            self.calls.append(("operator", name))
            return type("Properties", (), {})()

    class Layout:
        rows = []

        def row(self, align=False):
            self.rows.append(Row())
            return self.rows[-1]

    pin = type("Pin", (), {"control": "rig:foot_ik.L", "frame": 12, "target": (0.0, 0.0, 0.0)})
    contact = type("Contact", (), {"foot": "rig:foot.L", "start": 3, "end": 9})
    for ui_list, item, first in (
        (bpy.types.SPACEWARP_UL_pins, pin, ("label", "foot_ik.L")),
        (bpy.types.SPACEWARP_UL_contacts, contact, ("label", "foot.L")),
    ):
        layout = Layout()
        layout.rows = []
        drawer = type("Drawer", (_OneRowList,), {"draw_row": ui_list.draw_row})()
        drawer.draw_item(bpy.context, layout, None, item, 0, None, "")
        assert len(layout.rows) == 1 and layout.rows[0].calls[0] == first
        assert ("operator", "spacewarp.jump_to_frame") in layout.rows[0].calls
