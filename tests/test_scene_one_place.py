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
    from spacewarp_addon.scene.diagnostics.overlay import control_warnings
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
