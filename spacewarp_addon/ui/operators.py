"""Operators: thin wrappers that read properties, call scene/ and kernel/, and report."""

import bpy
from bpy.props import BoolProperty, StringProperty

import numpy as np

from ..kernel import cell_stretch
from ..scene.lattice_object import kernel_lattice
from .properties import stretch_thresholds


def _named_or_active_lattice(context, name: str):
    """The lattice object called ``name``, else the active object if it is a lattice."""
    ob = bpy.data.objects.get(name) if name else context.active_object
    if ob is None or ob.type != "LATTICE":
        return None
    return ob


class SPACEWARP_OT_check_lattice(bpy.types.Operator):
    """Measure how much the lattice stretches, shrinks or folds space in each cell.

    Stretched or shrunk cells make feet skate in the warped motion
    """

    bl_idname = "spacewarp.check_lattice"
    bl_label = "Check Lattice Stretch"
    bl_options = {"REGISTER", "UNDO"}

    lattice: StringProperty(
        name="Lattice",
        description="Lattice object to check (default: the active object)",
    )
    select: BoolProperty(
        name="Select Offending Points",
        description="Select the lattice points around cells that warn, deselect the others",
        default=False,
    )

    @classmethod
    def poll(cls, context):
        if context.mode not in {"OBJECT", "EDIT_LATTICE"}:
            cls.poll_message_set("Only in Object Mode or lattice Edit Mode")
            return False
        if context.active_object is None or context.active_object.type != "LATTICE":
            cls.poll_message_set("The active object must be a lattice")
            return False
        return True

    def execute(self, context):
        ob = _named_or_active_lattice(context, self.lattice)
        if ob is None:
            what = f"'{self.lattice}'" if self.lattice else "The active object"
            self.report({"ERROR"}, f"{what} is not a lattice object")
            return {"CANCELLED"}
        if context.mode == "EDIT_LATTICE":
            # Edit-mode changes reach the data only when edit mode is flushed.
            ob.update_from_editmode()
        try:
            lattice = kernel_lattice(ob, context.evaluated_depsgraph_get())
        except ValueError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        thresholds = stretch_thresholds(context)
        cells = cell_stretch(lattice, thresholds)
        if self.select:
            _select_points_of_cells(ob, cells.warns)
        total = cells.warns.size
        summary = (
            f"{ob.name}: {int(cells.stretched.sum())} of {total} cells stretched "
            f"(max {cells.max_stretch.max():.2f}x), {int(cells.shrunk.sum())} shrunk "
            f"(min {cells.min_stretch.min():.2f}x), {int(cells.folded.sum())} folded"
        )
        self.report({"WARNING"} if cells.warns.any() else {"INFO"}, summary)
        return {"FINISHED"}


def _select_points_of_cells(ob, cell_mask):
    """Select the corner points of every cell in ``cell_mask`` (l-1, m-1, n-1)."""
    data = ob.data
    shape = (data.points_u, data.points_v, data.points_w)
    selected = np.zeros(shape, dtype=bool)
    for di in (0, 1):
        for dj in (0, 1):
            for dk in (0, 1):
                selected[
                    di : shape[0] - 1 + di, dj : shape[1] - 1 + dj, dk : shape[2] - 1 + dk
                ] |= cell_mask
    flat = selected.transpose(2, 1, 0).reshape(-1)
    editing = ob.mode == "EDIT"
    if editing:
        # Edit mode works on its own copy of the points: write to the data, then reload it.
        bpy.ops.object.mode_set(mode="OBJECT")
    data.points.foreach_set("select", flat)
    if editing:
        bpy.ops.object.mode_set(mode="EDIT")


_CLASSES = (SPACEWARP_OT_check_lattice,)

register, unregister = bpy.utils.register_classes_factory(_CLASSES)
