"""Property groups saved with the .blend, and the add-on preferences."""

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    IntVectorProperty,
    PointerProperty,
    StringProperty,
)

from ..kernel import StretchThresholds
from ..kernel.overlay import DEFAULT_COLORS
from ..scene.lattice.pins import solve_live

#: The add-on's root package ("spacewarp_addon", or "bl_ext.<repo>.spacewarp" installed).
ADDON_PACKAGE = __package__.rpartition(".")[0]

_DEFAULTS = StretchThresholds()

INTERPOLATION_ITEMS = (
    (
        "BEZIER",
        "Bezier",
        "Bernstein polynomials over the whole lattice: smooth warps and "
        "orientations (the lattice modifier has no such mode)",
    ),
    (
        "LINEAR",
        "Linear",
        "Blender's linear lattice: local control, but orientations pop by a "
        "few degrees where a control crosses a cell face",
    ),
    ("CARDINAL", "Cardinal", "Blender's cardinal lattice type"),
    ("CATMULL_ROM", "Catmull-Rom", "Blender's Catmull-Rom lattice type"),
    ("BSPLINE", "B-Spline", "Blender's B-spline lattice type (its default)"),
)
ORIENTATION_ITEMS = (
    ("WORLD", "World", "Align the lattice with the world axes"),
    (
        "ARMATURE",
        "Armature",
        "Align the lattice with the first selected armature at the first frame",
    ),
)
OUTSIDE_ITEMS = (
    ("CLAMP", "Clamp", "Outside the box, carry on the displacement of the nearest face"),
    ("EXTEND", "Extend", "Outside the box, continue the warp smoothly (first order)"),
    ("FALLOFF", "Falloff", "Outside the box, fade the warp out over a border"),
)
ORTHOGONALIZE_ITEMS = (
    ("POLAR", "Nearest Rotation", "Orthogonalize the deformed axes as the nearest rotation"),
    ("KEEP_X", "Keep X", "Keep the deformed direction of the X axis exactly"),
    ("KEEP_Y", "Keep Y", "Keep the deformed direction of the Y axis (a bone's aim) exactly"),
    ("KEEP_Z", "Keep Z", "Keep the deformed direction of the Z axis exactly"),
)


class SpacewarpControl(bpy.types.PropertyGroup):
    """One warped control: an object, or a bone of an armature object."""

    target: PointerProperty(name="Object", type=bpy.types.Object)
    bone: StringProperty(name="Bone", description="Pose bone name; empty for the object itself")

    @property
    def label(self) -> str:
        name = self.target.name if self.target else "?"
        return f"{name}:{self.bone}" if self.bone else name


class SpacewarpSource(bpy.types.PropertyGroup):
    """The untouched source action of one warped object, kept by the first bake."""

    target: PointerProperty(name="Object", type=bpy.types.Object)
    source: PointerProperty(name="Source Action", type=bpy.types.Action)
    action: PointerProperty(name="Baked Action", type=bpy.types.Action)
    pose: StringProperty(
        name="Unkeyed Pose",
        description="The values of the transform channels the source does not key, "
        "before the first bake (JSON): a revert puts them back",
    )


class SpacewarpContact(bpy.types.PropertyGroup):
    """A frame range over which a foot stays on the ground through the warp."""

    foot: StringProperty(name="Foot", description="The foot, as 'Armature:bone'")
    start: IntProperty(name="Start", description="First frame on the ground")
    end: IntProperty(name="End", description="Last frame on the ground")


def _pin_edited(pin: bpy.types.PropertyGroup, context: bpy.types.Context):
    """While the live preview is on, an edited pin solves the lattice at once."""
    solve_live(context, pin.id_data)


class SpacewarpPin(bpy.types.PropertyGroup):
    """A control at a frame pinned to a world position (and orientation)."""

    control: StringProperty(
        name="Control", description="The control, as 'Armature:bone' or 'Object'"
    )
    frame: IntProperty(name="Frame", update=_pin_edited)
    target: FloatVectorProperty(name="Target", size=3, subtype="TRANSLATION", update=_pin_edited)
    use_rotation: BoolProperty(
        name="Orientation", description="Pin its orientation too", update=_pin_edited
    )
    rotation: FloatVectorProperty(
        name="Rotation",
        size=4,
        subtype="QUATERNION",
        default=(1.0, 0.0, 0.0, 0.0),
        update=_pin_edited,
    )
    weight: FloatProperty(name="Weight", default=1.0, min=1e-6, soft_max=10.0, update=_pin_edited)
    from_path: BoolProperty(name="From Path", description="Made by Follow Path")


class SpacewarpSettings(bpy.types.PropertyGroup):
    """What a Spacewarp lattice warps and how; stored on the lattice object."""

    is_warp: BoolProperty(name="Spacewarp Lattice", default=False)
    controls: CollectionProperty(type=SpacewarpControl)
    frame_start: IntProperty(name="Start")
    frame_end: IntProperty(name="End")
    interpolation: EnumProperty(name="Interpolation", items=INTERPOLATION_ITEMS, default="BEZIER")
    outside: EnumProperty(name="Outside", items=OUTSIDE_ITEMS, default="CLAMP")
    falloff: FloatProperty(name="Falloff", default=0.25, min=0.01, max=10.0)
    orthogonalize: EnumProperty(name="Axes", items=ORTHOGONALIZE_ITEMS, default="POLAR")
    padding: FloatProperty(name="Padding", default=0.1, min=0.0, max=10.0)
    orientation: EnumProperty(name="Orientation", items=ORIENTATION_ITEMS, default="WORLD")
    resolution: IntVectorProperty(name="Resolution", size=3, default=(4, 4, 4), min=2, max=64)
    report: StringProperty(name="Last Report", description="What the last bake did")
    sources: CollectionProperty(type=SpacewarpSource)
    plants: BoolProperty(
        name="Keep Feet Planted",
        description="Hold every foot still while it is on the ground in the source motion "
        "(IK foot controls held, FK legs solved by two-bone IK, the root lowered where a "
        "foot is out of reach)",
        default=True,
    )
    feet: StringProperty(
        name="Feet",
        description="Foot bones, as 'Armature:bone_glob' or 'bone_glob' separated by ';' "
        "(empty: found from the skeleton); used when the lattice is built",
    )
    contacts: CollectionProperty(type=SpacewarpContact)
    pins: CollectionProperty(type=SpacewarpPin)
    active_pin: IntProperty(name="Active Pin", default=0)
    pin_moves: BoolProperty(
        name="Pin Moved Controls",
        description="While the live preview is on, a control moved in the viewport is "
        "pinned where it was moved (and the lattice solved) instead of being keyed",
        default=True,
    )
    still_lattice: BoolProperty(
        name="Still Lattice",
        description="Meet the pins with one lattice for all frames, as well as it can (each "
        "pin's miss is reported), instead of keying the lattice where they conflict",
        default=False,
    )
    active_contact: IntProperty(name="Active Contact", default=0)
    show_warnings: BoolProperty(
        name="Show Warnings",
        description="Draw the lattice cells coloured by stretch and the controls' paths, "
        "source and warped, with a dot per frame coloured by the stretch there",
        default=True,
    )
    preview: BoolProperty(
        name="Live Preview",
        description="Play and scrub the controls as warped while the lattice is edited "
        "(their F-curves stay untouched until Bake)",
        default=False,
        update=lambda self, context: _toggle_preview(self, context),
    )


def _toggle_preview(settings: SpacewarpSettings, context: bpy.types.Context):
    from .preview import toggle

    toggle(settings, context)


class SpacewarpPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    resolution: IntVectorProperty(
        name="Resolution",
        description="Default lattice resolution",
        size=3,
        default=(4, 4, 4),
        min=2,
        max=64,
    )
    interpolation: EnumProperty(
        name="Interpolation",
        items=INTERPOLATION_ITEMS,
        default="BEZIER",
        description="Default interpolation of new lattices",
    )
    padding: FloatProperty(name="Padding", default=0.1, min=0.0, max=10.0)
    orientation: EnumProperty(name="Orientation", items=ORIENTATION_ITEMS, default="WORLD")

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

    color_ok: FloatVectorProperty(
        name="Within Limits",
        subtype="COLOR",
        size=4,
        min=0,
        max=1,
        default=tuple(DEFAULT_COLORS[0]),
    )
    color_warning: FloatVectorProperty(
        name="Warning", subtype="COLOR", size=4, min=0, max=1, default=tuple(DEFAULT_COLORS[1])
    )
    color_beyond: FloatVectorProperty(
        name="Beyond", subtype="COLOR", size=4, min=0, max=1, default=tuple(DEFAULT_COLORS[2])
    )
    color_folded: FloatVectorProperty(
        name="Folded", subtype="COLOR", size=4, min=0, max=1, default=tuple(DEFAULT_COLORS[3])
    )

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        column = layout.column(heading="New Lattices")
        for name in ("resolution", "interpolation", "padding", "orientation"):
            column.prop(self, name)
        column = layout.column(heading="Warnings")
        column.prop(self, "shrink_threshold")
        column.prop(self, "stretch_threshold")
        column = layout.column(heading="Colours")
        for name in ("color_ok", "color_warning", "color_beyond", "color_folded"):
            column.prop(self, name)


def preferences(context: bpy.types.Context) -> bpy.types.AddonPreferences | None:
    """The add-on preferences, or None when registered without them."""
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return None if addon is None else addon.preferences


def overlay_colors(context: bpy.types.Context) -> "np.ndarray":
    """(4, 4) RGBA per severity (within limits, warning, beyond, folded)."""
    import numpy as np

    addon = context.preferences.addons.get(ADDON_PACKAGE)
    if addon is None or addon.preferences is None:
        return DEFAULT_COLORS
    prefs = addon.preferences
    return np.array(
        [prefs.color_ok, prefs.color_warning, prefs.color_beyond, prefs.color_folded], float
    )


def stretch_thresholds(context: bpy.types.Context) -> StretchThresholds:
    """The user's warning thresholds, or the defaults when the add-on was
    registered without its preferences (a bare ``register()`` call)."""
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    if addon is None or addon.preferences is None:
        return _DEFAULTS
    prefs = addon.preferences
    return StretchThresholds(prefs.shrink_threshold, prefs.stretch_threshold)


_CLASSES = (
    SpacewarpControl,
    SpacewarpSource,
    SpacewarpContact,
    SpacewarpPin,
    SpacewarpSettings,
    SpacewarpPreferences,
)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_CLASSES)


def register() -> None:
    _register_classes()
    bpy.types.Object.spacewarp = PointerProperty(type=SpacewarpSettings)


def unregister() -> None:
    del bpy.types.Object.spacewarp
    _unregister_classes()
