"""Add-on preferences: default settings and warning thresholds."""

import bpy
from bpy.props import FloatProperty

from ..kernel import StretchThresholds

#: The add-on's root package ("spacewarp_addon", or "bl_ext.<repo>.spacewarp" installed).
ADDON_PACKAGE = __package__.rpartition(".")[0]

_DEFAULTS = StretchThresholds()


class SpacewarpPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    shrink_threshold: FloatProperty(
        name="Shrink Warning",
        description="Warn where the lattice squeezes space below this factor along some axis",
        default=_DEFAULTS.shrink,
        min=0.01,
        max=1.0,
    )
    stretch_threshold: FloatProperty(
        name="Stretch Warning",
        description="Warn where the lattice stretches space beyond this factor along some axis",
        default=_DEFAULTS.stretch,
        min=1.0,
        max=100.0,
    )

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        column = layout.column(heading="Warnings")
        column.prop(self, "shrink_threshold")
        column.prop(self, "stretch_threshold")


def stretch_thresholds(context) -> StretchThresholds:
    """The user's warning thresholds, or the defaults when the add-on was
    registered without its preferences (a bare ``register()`` call)."""
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    if addon is None or addon.preferences is None:
        return _DEFAULTS
    prefs = addon.preferences
    return StretchThresholds(prefs.shrink_threshold, prefs.stretch_threshold)


_CLASSES = (SpacewarpPreferences,)

register, unregister = bpy.utils.register_classes_factory(_CLASSES)
