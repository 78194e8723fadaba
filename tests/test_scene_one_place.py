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
