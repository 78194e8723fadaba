"""The Spacewarp tab in the 3D View sidebar."""

import bpy

from ..scene.bake.layer import lattice_layers, slide_note
from ..scene.capture.samples import has_samples
from ..scene.diagnostics.warnings import warnings
from ..scene.feet.plants import feet_rows
from ..scene.lattice.lattice_object import is_spacewarp_lattice
from .properties import stretch_thresholds


def _active_spacewarp_lattice(context: bpy.types.Context):
    ob = context.active_object
    return ob if is_spacewarp_lattice(ob) else None


def _draw_warnings(layout: bpy.types.UILayout, context: bpy.types.Context, warp: bpy.types.Object):
    """Each warning kind with its first frames, a jump button per frame and, for
    cells, a button that selects the offending lattice points."""
    if not has_samples(warp):
        return
    found = warnings(context, warp, stretch_thresholds(context))
    if not found:
        layout.label(text="No warnings: no cell stretches, shrinks or folds", icon="CHECKMARK")
        return
    for kind, frames in found.items():
        row = layout.row(align=True)
        row.label(text=f"{kind}: frames {frames[0]} to {frames[-1]}", icon="ERROR")
        for frame in frames[:3]:
            row.operator("spacewarp.jump_to_frame", text=str(frame)).frame = frame
        if kind in ("stretch", "shrink", "fold"):
            row.operator(
                "spacewarp.check_lattice", text="", icon="RESTRICT_SELECT_OFF"
            ).select = True


class _OneRowList:
    """A UI list drawing each item on one row (``draw_row``)."""

    def draw_item(
        self,
        context: bpy.types.Context,
        layout: bpy.types.UILayout,
        data: bpy.types.AnyType,
        item: bpy.types.AnyType,
        icon: int,
        active_data: bpy.types.AnyType,
        active_property: str,
    ) -> None:
        row = layout.row(align=True)
        self.draw_row(row, item)


class SPACEWARP_UL_contacts(_OneRowList, bpy.types.UIList):
    """A foot's contacts with the ground: the foot, its first and last frame."""

    def draw_row(self, row: bpy.types.UILayout, item: bpy.types.AnyType) -> None:
        row.label(text=item.foot.rpartition(":")[2] or "?", icon="BONE_DATA")
        row.prop(item, "start", text="")
        row.prop(item, "end", text="")
        row.operator("spacewarp.jump_to_frame", text="", icon="TIME").frame = item.start


class SPACEWARP_UL_pins(_OneRowList, bpy.types.UIList):
    """Pins: the control, its frame (a jump button) and its target."""

    def draw_row(self, row: bpy.types.UILayout, item: bpy.types.AnyType) -> None:
        row.label(text=item.control.rpartition(":")[2] or item.control, icon="PINNED")
        row.operator("spacewarp.jump_to_frame", text=str(item.frame)).frame = item.frame
        row.prop(item, "target", text="")


def _draw_pins(layout: bpy.types.UILayout, settings: bpy.types.PropertyGroup):
    column = layout.column(align=True)
    column.label(text="Pins", icon="PINNED")
    column.template_list("SPACEWARP_UL_pins", "", settings, "pins", settings, "active_pin", rows=3)
    row = column.row(align=True)
    row.operator("spacewarp.add_pin", icon="ADD")
    row.operator("spacewarp.remove_pin", text="", icon="REMOVE")
    row = column.row(align=True)
    row.operator("spacewarp.solve_pins", icon="CON_PIVOT")
    row.prop(settings, "still_lattice")
    column.prop(settings, "pin_moves")


def _draw_feet(
    layout: bpy.types.UILayout,
    settings: bpy.types.PropertyGroup,
    lattice: bpy.types.Object | None = None,
):
    column = layout.column(align=True)
    column.prop(settings, "plants")
    if not settings.plants:
        return
    for text, icon in feet_rows(lattice) if lattice is not None else ():
        column.label(text=text, icon=icon)
    column.template_list(
        "SPACEWARP_UL_contacts", "", settings, "contacts", settings, "active_contact", rows=3
    )
    row = column.row(align=True)
    row.operator("spacewarp.add_contact", icon="ADD")
    row.operator("spacewarp.remove_contact", text="", icon="REMOVE")
    row.operator("spacewarp.detect_contacts", text="", icon="FILE_REFRESH")


def _draw_layers(layout: bpy.types.UILayout, warp: bpy.types.Object):
    """The lattice's layers: each object's influence slider and mute toggle."""
    found = lattice_layers(warp)
    if not found:
        return
    column = layout.column(align=True)
    for owner, track in found:
        row = column.row(align=True)
        row.prop(track, "mute", text="", invert_checkbox=True)
        row.prop(track.strips[0], "influence", text=f"{owner.name}: {track.name}", slider=True)
    column.operator("spacewarp.apply_layer", icon="CHECKMARK")
    note = slide_note(warp)
    if note:
        column.label(text=note, icon="INFO")


class VIEW3D_PT_spacewarp(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Spacewarp"
    bl_label = "Spacewarp"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        warp = _active_spacewarp_lattice(context)
        if warp is not None:
            settings = warp.spacewarp
            column = layout.column(align=True)
            column.label(
                text=f"{warp.name}: {len(settings.controls)} controls, "
                f"frames {settings.frame_start} to {settings.frame_end}",
                icon="LATTICE_DATA",
            )
            for item in settings.controls:
                icon = "BONE_DATA" if item.bone else "OBJECT_DATA"
                column.operator(
                    "spacewarp.select_control", text=item.label, icon=icon
                ).control = item.label
            if settings.interpolation == "LINEAR":
                column.label(text="Linear: orientations pop at cell faces", icon="INFO")
            column.prop(settings, "preview")
            column.prop(settings, "show_warnings")
            _draw_warnings(column, context, warp)
            _draw_feet(column, settings, warp)
            _draw_pins(column, settings)
            row = column.row(align=True)
            row.operator("spacewarp.bake", icon="REC").target = "ACTION"
            row.operator("spacewarp.bake", text="Bake as Layer", icon="NLA").target = "LAYER"
            _draw_layers(column, warp)
            column.operator("spacewarp.revert", icon="LOOP_BACK")
            column.operator("spacewarp.simplify", icon="IPO_BEZIER")
            column.operator("spacewarp.make_variations", icon="MOD_PARTICLES")
            row = column.row(align=True)
            row.operator("spacewarp.save_preset", icon="EXPORT")
            row.operator("spacewarp.load_preset", icon="IMPORT")
            column.operator("spacewarp.check_lattice", icon="VIEWZOOM")
            for line in settings.report.splitlines()[:12]:
                column.label(text=line)
            return
        ob = context.active_object
        if ob is not None and ob.type == "LATTICE":
            data = ob.data
            column = layout.column(align=True)
            column.label(
                text=f"{ob.name}: {data.points_u} x {data.points_v} x {data.points_w}",
                icon="LATTICE_DATA",
            )
            column.operator("spacewarp.check_lattice", icon="VIEWZOOM")
            return
        if context.selected_pose_bones or context.selected_objects:
            layout.operator("spacewarp.build_lattice", icon="LATTICE_DATA")
            return
        layout.label(text="Select the controls to warp, or a lattice", icon="INFO")


_CLASSES = (SPACEWARP_UL_contacts, SPACEWARP_UL_pins, VIEW3D_PT_spacewarp)

register, unregister = bpy.utils.register_classes_factory(_CLASSES)
