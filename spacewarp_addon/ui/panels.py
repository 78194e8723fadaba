"""The Spacewarp tab in the 3D View sidebar."""

import bpy


class VIEW3D_PT_spacewarp(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Spacewarp"
    bl_label = "Spacewarp"

    def draw(self, context):
        layout = self.layout
        ob = context.active_object
        if ob is None or ob.type != "LATTICE":
            layout.label(text="Select a lattice to check its stretch", icon="INFO")
            return
        data = ob.data
        column = layout.column(align=True)
        column.label(
            text=f"{ob.name}: {data.points_u} x {data.points_v} x {data.points_w}",
            icon="LATTICE_DATA",
        )
        column.operator("spacewarp.check_lattice", icon="VIEWZOOM")


_CLASSES = (VIEW3D_PT_spacewarp,)

register, unregister = bpy.utils.register_classes_factory(_CLASSES)
