"""The Spacewarp tab in the 3D View sidebar."""

import bpy


def _active_spacewarp_lattice(context):
    ob = context.active_object
    if ob is not None and ob.type == "LATTICE" and ob.spacewarp.is_warp:
        return ob
    return None


class VIEW3D_PT_spacewarp(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Spacewarp"
    bl_label = "Spacewarp"

    def draw(self, context):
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
                column.label(text=item.label, icon="BONE_DATA" if item.bone else "OBJECT_DATA")
            if settings.interpolation == "LINEAR":
                column.label(text="Linear: orientations pop at cell faces", icon="INFO")
            column.operator("spacewarp.bake", icon="REC")
            column.operator("spacewarp.revert", icon="LOOP_BACK")
            column.operator("spacewarp.simplify", icon="IPO_BEZIER")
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


_CLASSES = (VIEW3D_PT_spacewarp,)

register, unregister = bpy.utils.register_classes_factory(_CLASSES)
