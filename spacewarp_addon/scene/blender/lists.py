"""The lists of a lattice's settings (its pins, its feet's contacts): Blender
collection properties shown with an active index."""

from __future__ import annotations

import bpy


def remove_item(settings: bpy.types.PropertyGroup, items: str, active: str, index: int) -> bool:
    """Remove item ``index`` of the collection ``settings.<items>`` and make its
    successor (else the new last item) active in ``settings.<active>``; 0 once
    the list is empty, as a list that never held anything. False when there is
    no item ``index`` (nothing changes)."""
    collection = getattr(settings, items)
    if not 0 <= index < len(collection):
        return False
    collection.remove(index)
    setattr(settings, active, max(min(index, len(collection) - 1), 0))
    return True
