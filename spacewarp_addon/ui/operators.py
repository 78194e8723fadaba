"""Operators: thin wrappers that read properties, call scene/ and kernel/, and report."""

import contextlib
import os
from collections.abc import Callable

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    IntVectorProperty,
    StringProperty,
)

from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..kernel import cell_stretch
from ..kernel.errors import InputError
from ..kernel.preset import Preset
from ..scene.bake.curves import BakeReport, BakeSettings
from ..scene.bake.layer import apply_layer, lattice_layers, layer_fcurves
from ..scene.bake.simplify import baked_fcurves, object_fcurves, simplify_fcurves
from ..scene.bake.sources import SOURCE_SUFFIX
from ..scene.blender.controls import ControlRef, selected_controls
from ..scene.feet.plants import add_contact, plant_setup_of, redetect_contacts, remove_contact
from ..scene.lattice.lattice_object import (
    is_spacewarp_lattice,
    kernel_lattice,
    lattice_of_selection,
    select_points_of_cells,
    warp_options,
)
from ..scene.lattice.paths import curve_points, follow_path
from ..scene.lattice.pins import PinReport, add_pin, remove_pin, solve_lattice, solve_live
from ..scene.lattice.presets import apply_preset, keyed_preset
from ..scene.session import LatticeOptions, bake, build_lattice, revert, start_bake
from .properties import (
    INTERPOLATION_ITEMS,
    ORIENTATION_ITEMS,
    ORTHOGONALIZE_ITEMS,
    OUTSIDE_ITEMS,
    preferences,
    stretch_thresholds,
)


def _named_or_active_lattice(context: bpy.types.Context, name: str):
    """The lattice object called ``name``, else the active object if it is a lattice."""
    ob = bpy.data.objects.get(name) if name else context.active_object
    if ob is None or ob.type != "LATTICE":
        return None
    return ob


def spacewarp_lattice(context: bpy.types.Context, name: str = "") -> bpy.types.Object | None:
    """The named Spacewarp lattice; with no name the active object if it is one,
    else the lattice of the selected controls (Pose Mode right after Build);
    None if there is none."""
    ob = _named_or_active_lattice(context, name)
    if is_spacewarp_lattice(ob):
        return ob
    return None if name else lattice_of_selection(context)


@contextlib.contextmanager
def _progress(context: bpy.types.Context, total: int):
    """The window manager's progress indicator around long work; yields the
    ``progress(done, total)`` callback the scene functions take."""
    wm = context.window_manager
    wm.progress_begin(0, max(total, 1))
    try:
        yield lambda done, _total: wm.progress_update(done)
    finally:
        wm.progress_end()


def _parse_controls(text: str) -> list[ControlRef]:
    labels = [s.strip() for s in text.replace(",", ";").split(";")]
    return [ControlRef.parse(label) for label in labels if label]


class SPACEWARP_OT_build_lattice(bpy.types.Operator):
    """Build a lattice around the selected controls' motion over the frame range.

    Edit the lattice afterwards to warp the space the controls move through
    """

    bl_idname = "spacewarp.build_lattice"
    bl_label = "Build Spacewarp Lattice"
    bl_options = {"REGISTER", "UNDO"}

    controls: StringProperty(
        name="Controls",
        description="Controls to warp, as 'Armature:bone' or 'Object' separated by ';' "
        "(default: the selected pose bones and objects)",
    )
    use_scene_range: BoolProperty(
        name="Scene Range", description="Use the scene's frame range", default=True
    )
    frame_start: IntProperty(name="Start", default=1)
    frame_end: IntProperty(name="End", default=250)
    # Soft limits only: a resolution out of Blender's 2 to 64 is refused, not clamped.
    resolution: IntVectorProperty(
        name="Resolution", size=3, default=(4, 4, 4), soft_min=2, soft_max=64
    )
    padding: FloatProperty(
        name="Padding",
        description="Free space around the motion on each side, as a fraction of its size",
        default=0.1,
        min=0.0,
        max=10.0,
    )
    orientation: EnumProperty(name="Orientation", items=ORIENTATION_ITEMS, default="WORLD")
    interpolation: EnumProperty(name="Interpolation", items=INTERPOLATION_ITEMS, default="BEZIER")
    outside: EnumProperty(name="Outside", items=OUTSIDE_ITEMS, default="CLAMP")
    orthogonalize: EnumProperty(name="Axes", items=ORTHOGONALIZE_ITEMS, default="POLAR")
    plants: BoolProperty(
        name="Keep Feet Planted",
        description="Hold every foot still through the warp while it is on the ground in "
        "the source (the legs are captured with the controls)",
        default=True,
    )
    feet: StringProperty(
        name="Feet",
        description="Foot bones, as 'Armature:bone_glob' or 'bone_glob' separated by ';' "
        "(default: found from the skeleton)",
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.mode not in {"OBJECT", "POSE"}:
            cls.poll_message_set("Only in Object Mode or Pose Mode")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        # Settings not given start from the defaults in the add-on preferences.
        prefs = preferences(context)
        if prefs is not None:
            for name in ("resolution", "interpolation", "padding", "orientation"):
                if not self.properties.is_property_set(name):
                    setattr(self, name, getattr(prefs, name))
        scene = context.scene
        start, end = (
            (scene.frame_start, scene.frame_end)
            if self.use_scene_range
            else (self.frame_start, self.frame_end)
        )
        options = LatticeOptions(
            tuple(self.resolution),
            self.padding,
            self.orientation,
            self.interpolation,
            self.outside,
            self.orthogonalize,
            self.plants,
            self.feet,
        )
        try:
            refs = _parse_controls(self.controls) if self.controls else selected_controls(context)
            with _progress(context, max(end - start + 1, 1)) as progress:
                ob = build_lattice(context, refs, start, end, options, progress)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if context.mode == "OBJECT":
            for other in context.selected_objects:
                other.select_set(False)
            ob.select_set(True)
            context.view_layer.objects.active = ob
        count = len(ob.spacewarp.controls)
        self.report(
            {"INFO"}, f"Built '{ob.name}' around {count} controls over frames {start} to {end}"
        )
        return {"FINISHED"}


def _lattice_missing(operator: bpy.types.Operator, name: str):
    what = f"'{name}'" if name else "The active object"
    operator.report(
        {"ERROR"}, f"{what} is not a Spacewarp lattice: build one with Build Spacewarp Lattice"
    )
    return {"CANCELLED"}


class SPACEWARP_OT_bake(bpy.types.Operator):
    """Write the warped motion of the lattice's controls into their F-curves.

    The first bake keeps an untouched copy of each source action; every bake
    starts again from it
    """

    bl_idname = "spacewarp.bake"
    bl_label = "Bake Spacewarp"
    bl_options = {"REGISTER", "UNDO"}

    lattice: StringProperty(
        name="Lattice", description="Spacewarp lattice object (default: the active object)"
    )
    mode: EnumProperty(
        name="Mode",
        items=(
            (
                "KEEP_KEYS",
                "Keep Keys",
                "Keep the existing keys at their frames and change their values and handles; "
                "fall back where that misses the tolerance",
            ),
            ("ALL_FRAMES", "All Frames", "Key every frame of the range"),
        ),
        default="KEEP_KEYS",
    )
    fallback: EnumProperty(
        name="Fallback",
        items=(
            ("REFINE", "Refine", "Insert the fewest extra keys where the error is largest"),
            ("CHANNEL", "Channel", "Bake the whole channel on every frame, then simplify it"),
        ),
        default="REFINE",
    )
    simplify: BoolProperty(
        name="Simplify",
        description="With All Frames, reduce the baked keys within the tolerances",
        default=False,
    )
    location_tolerance: FloatProperty(
        name="Location Tolerance",
        description="Largest acceptable position error: with Simplify, the distance from the "
        "warped motion at frames and quarter frames; with Keep Keys, per location channel "
        "(a distance of up to 1.7 times it)",
        default=0.001,
        min=0.0,
        unit="LENGTH",
    )
    rotation_tolerance: FloatProperty(
        name="Rotation Tolerance",
        description="Largest acceptable rotation error, in degrees, as the angle of the rotation",
        default=0.1,
        min=0.0,
    )
    target: EnumProperty(
        name="Target",
        items=(
            ("ACTION", "Action", "Write the warp into the active actions"),
            (
                "LAYER",
                "Layer",
                "Leave the source actions as they are and put the warp on an NLA track "
                "above them, to fade, mute, apply or remove",
            ),
        ),
        default="ACTION",
    )

    _steps = None
    _timer = None

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.mode not in {"OBJECT", "POSE", "EDIT_LATTICE"}:
            cls.poll_message_set("Only in Object Mode, Pose Mode or lattice Edit Mode")
            return False
        return True

    def _settings(self, context: bpy.types.Context) -> BakeSettings:
        # Scene units to Blender units: a 1 mm tolerance is 1 mm at any unit scale.
        unit = context.scene.unit_settings.scale_length or 1.0
        return BakeSettings(
            self.mode,
            self.fallback,
            self.location_tolerance / unit,
            self.rotation_tolerance,
            self.simplify,
            self.target,
        )

    def _lattice(self, context: bpy.types.Context):
        ob = spacewarp_lattice(context, self.lattice)
        if ob is not None and ob.mode == "EDIT":
            # Points moved in edit mode reach the lattice data only when flushed.
            ob.update_from_editmode()
        return ob

    def _finish(self, report: BakeReport):
        settings = self._settings(bpy.context)
        missed = report.missed(settings.location_tolerance, settings.rotation_tolerance)
        warn = report.outside_frames or report.folded_frames or missed
        level = "WARNING" if warn else "INFO"
        self.report({level}, report.summary())
        return {"FINISHED"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = self._lattice(context)
        if ob is None:
            return _lattice_missing(self, self.lattice)
        wm = context.window_manager
        wm.progress_begin(0, len(ob.spacewarp.controls))
        try:
            report = bake(context, ob, self._settings(context), lambda d, _t: wm.progress_update(d))
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        return self._finish(report)

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        ob = self._lattice(context)
        if ob is None:
            return _lattice_missing(self, self.lattice)
        try:
            self._steps = start_bake(context, ob, self._settings(context))
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, len(ob.spacewarp.controls))
        self._timer = wm.event_timer_add(0.001, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if event.type == "ESC":
            self._stop(context)
            self._steps.close()  # puts every action back as it was
            self.report({"WARNING"}, "Bake cancelled: every action is as it was")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        try:
            done, _ = next(self._steps)
        except StopIteration as stop:
            self._stop(context)
            return self._finish(stop.value)
        except InputError as error:
            self._stop(context)  # the failed bake has put every action back
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        except Exception:
            self._stop(context)  # the failed bake has put every action back
            raise
        context.window_manager.progress_update(done)
        return {"RUNNING_MODAL"}

    def _stop(self, context: bpy.types.Context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()


def _source_copies_left(operator: bpy.types.Operator, name: str):
    """Revert without its lattice: say which source copies are left, and how
    to get the source motion back from them."""
    copies = [a.name for a in bpy.data.actions if a.name.endswith(SOURCE_SUFFIX)]
    if not copies:
        return _lattice_missing(operator, name)
    what = f"'{name}'" if name else "The active object"
    shown = ", ".join(f"'{c}'" for c in copies[:5]) + (" ..." if len(copies) > 5 else "")
    operator.report(
        {"ERROR"},
        f"{what} is not a Spacewarp lattice, so Revert cannot restore from it; the source "
        f"copies {shown} still exist: assign one as its object's action in the Action "
        f"Editor (or undo the lattice's deletion) to get the source motion back",
    )
    return {"CANCELLED"}


def _on_lattice(
    operator: bpy.types.Operator,
    context: bpy.types.Context,
    run: Callable[[bpy.types.Object], int],
    done: str,
    missing: Callable[[bpy.types.Operator, str], set[str]] | None = None,
):
    """Run ``run(lattice)`` on the operator's Spacewarp lattice and report:
    ``done`` with the count it returns, or the reason nothing changed
    (InputError: nothing was baked, or the layer cannot be merged);
    ``missing(operator, name)`` where there is no lattice."""
    ob = spacewarp_lattice(context, operator.lattice)
    if ob is None:
        return (missing or _lattice_missing)(operator, operator.lattice)
    try:
        count = run(ob)
    except InputError as error:
        operator.report({"ERROR"}, str(error))
        return {"CANCELLED"}
    operator.report({"INFO"}, done.format(count))
    return {"FINISHED"}


class SPACEWARP_OT_revert(bpy.types.Operator):
    """Give the lattice's controls their source animation back, exactly as it was
    before the first bake"""

    bl_idname = "spacewarp.revert"
    bl_label = "Revert Spacewarp Bake"
    bl_options = {"REGISTER", "UNDO"}

    lattice: StringProperty(
        name="Lattice", description="Spacewarp lattice object (default: the active object)"
    )

    def execute(self, context: bpy.types.Context) -> set[str]:
        return _on_lattice(
            self, context, revert, "Restored the source animation of {} objects",
            missing=_source_copies_left,
        )  # fmt: skip


class SPACEWARP_OT_apply_layer(bpy.types.Operator):
    """Merge the lattice's layer into the source actions, keeping the animator's
    keys, and remove its track (Revert then gives the source back)"""

    bl_idname = "spacewarp.apply_layer"
    bl_label = "Apply Spacewarp Layer"
    bl_options = {"REGISTER", "UNDO"}

    lattice: StringProperty(
        name="Lattice", description="Spacewarp lattice object (default: the active object)"
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.mode not in {"OBJECT", "POSE", "EDIT_LATTICE"}:
            cls.poll_message_set("Only in Object Mode, Pose Mode or lattice Edit Mode")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        return _on_lattice(
            self, context, apply_layer, "Merged the layer into the source action of {} objects"
        )


class _PresetFile:
    """What the preset operators share: a .json file and the lattice it is for."""

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    lattice: StringProperty(name="Lattice", description="Spacewarp lattice (default: active)")


class SPACEWARP_OT_save_preset(_PresetFile, bpy.types.Operator, ExportHelper):
    """Save the lattice's warp as a preset (box fractions, any clip size or length)"""

    bl_idname = "spacewarp.save_preset"
    bl_label = "Save Warp Preset"

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = spacewarp_lattice(context, self.lattice)
        if ob is None:
            return _lattice_missing(self, self.lattice)
        preset, note = keyed_preset(context, ob)
        text = preset.to_json()
        filepath = self.filepath
        if not os.path.isdir(filepath):  # a folder stays one: writing it fails, saying so
            filepath = bpy.path.ensure_ext(filepath, self.filename_ext)
        try:
            with open(filepath, "w", encoding="utf-8") as handle:
                handle.write(text)
        except OSError as error:
            self.report({"ERROR"}, f"Could not write the preset: {error}")
            return {"CANCELLED"}
        saved = f"Saved the warp of '{ob.name}' to {filepath}"
        if note:
            self.report({"WARNING"}, f"{saved}; {note}")
        else:
            self.report({"INFO"}, saved)
        return {"FINISHED"}


class SPACEWARP_OT_load_preset(_PresetFile, bpy.types.Operator, ImportHelper):
    """Warp the lattice by a preset (the preset's resolution must match)"""

    bl_idname = "spacewarp.load_preset"
    bl_label = "Load Warp Preset"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = spacewarp_lattice(context, self.lattice)
        if ob is None:
            return _lattice_missing(self, self.lattice)
        try:
            with open(self.filepath, "rb") as handle:
                preset = Preset.from_json(handle.read())
            apply_preset(ob, preset, context)
        except OSError as error:
            self.report({"ERROR"}, f"Could not read the preset: {error}")
            return {"CANCELLED"}
        except InputError as error:
            self.report({"ERROR"}, f"Preset not loaded: {error}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Loaded {self.filepath} onto '{ob.name}'")
        return {"FINISHED"}


class SPACEWARP_OT_make_variations(bpy.types.Operator):
    """Bake crowd variations of the lattice's controls: each through its own random
    smooth lattice, into its own copy of the actions (<action>.var01 ...), every
    cell within the stretch warnings. The source actions stay as they are"""

    bl_idname = "spacewarp.make_variations"
    bl_label = "Make Variations"
    bl_options = {"REGISTER", "UNDO"}

    lattice: StringProperty(name="Lattice", description="Spacewarp lattice (default: active)")
    count: IntProperty(name="Variations", default=8, min=1, max=1000)
    seed: IntProperty(name="Seed", description="Variation n uses Seed + n - 1", default=0)
    amount: FloatProperty(
        name="Amount",
        description="Largest offset of a lattice point, in fractions of the box",
        default=0.02,
        min=0.001,
        max=0.5,
    )
    ground_plane: BoolProperty(name="Ground Plane Only", default=False)

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..scene.variations import make_variations

        ob = spacewarp_lattice(context, self.lattice)
        if ob is None:
            return _lattice_missing(self, self.lattice)
        wm = context.window_manager
        wm.progress_begin(0, self.count)
        try:
            made = make_variations(
                context,
                ob,
                self.count,
                self.seed,
                self.amount,
                thresholds=stretch_thresholds(context),
                ground_plane=self.ground_plane,
            )
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        names = ", ".join(name for v in made[:3] for name in v.actions.values())
        self.report(
            {"INFO"}, f"Made {len(made)} variations ({names}{', ...' if len(made) > 3 else ''})"
        )
        return {"FINISHED"}


class SPACEWARP_OT_select_control(bpy.types.Operator):
    """Select this warped control (its bone in Pose Mode, or the object)"""

    bl_idname = "spacewarp.select_control"
    bl_label = "Select Control"
    bl_options = {"REGISTER", "UNDO"}

    control: StringProperty(name="Control", description="'Armature:bone' or 'Object'")

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            ControlRef.parse(self.control).select(context)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        return {"FINISHED"}


class SPACEWARP_OT_jump_to_frame(bpy.types.Operator):
    """Go to a frame where the warp warns"""

    bl_idname = "spacewarp.jump_to_frame"
    bl_label = "Jump to Frame"

    frame: IntProperty(name="Frame")

    def execute(self, context: bpy.types.Context) -> set[str]:
        context.scene.frame_set(self.frame)
        return {"FINISHED"}


class SPACEWARP_OT_simplify(bpy.types.Operator):
    """Reduce keys to the fewest Bezier keys whose curve stays within the given
    error at every frame and quarter frame"""

    bl_idname = "spacewarp.simplify"
    bl_label = "Simplify Curves"
    bl_options = {"REGISTER", "UNDO"}

    scope: EnumProperty(
        name="Curves",
        items=(
            (
                "AUTO",
                "Automatic",
                "Selected Graph Editor curves, else the active Spacewarp "
                "lattice's baked channels, else the active object's curves",
            ),
            ("SELECTED", "Selected", "The F-curves selected in the Graph Editor"),
            ("LATTICE", "Baked Channels", "The channels the active Spacewarp lattice baked"),
            ("OBJECT", "Active Object", "Every F-curve of the active object's action"),
        ),
        default="AUTO",
    )
    lattice: StringProperty(name="Lattice", description="Spacewarp lattice for Baked Channels")
    tolerance: FloatProperty(
        name="Max Error",
        description="Largest value change allowed (scene units for locations)",
        default=0.001,
        min=1e-7,
        unit="LENGTH",
    )
    rotation_tolerance: FloatProperty(
        name="Max Rotation Error",
        description="In degrees, for rotation curves",
        default=0.1,
        min=1e-5,
    )

    def _fcurves(self, context: bpy.types.Context):
        """(F-curves, (first, last) frame or None) for the scope, or (None, why)."""
        scope = self.scope
        selected = getattr(context, "selected_editable_fcurves", None)
        if scope == "SELECTED" or (scope == "AUTO" and selected):
            return list(selected or []), None
        warp = spacewarp_lattice(context, self.lattice)
        if scope == "LATTICE" or (scope == "AUTO" and warp is not None):
            if warp is None:
                return None, "No Spacewarp lattice to take the baked channels from"
            if lattice_layers(warp):  # baked as a layer: its changes, the source untouched
                return layer_fcurves(warp), (warp.spacewarp.frame_start, warp.spacewarp.frame_end)
            return baked_fcurves(warp)
        curves = object_fcurves(context.active_object)
        if curves is None:
            return None, "The active object has no animation to simplify"
        return curves, None

    def execute(self, context: bpy.types.Context) -> set[str]:
        curves, extra = self._fcurves(context)
        if curves is None:
            self.report({"ERROR"}, extra)
            return {"CANCELLED"}
        first, last = extra or (None, None)
        summary = simplify_fcurves(curves, self.tolerance, self.rotation_tolerance, first, last)
        if not summary.curves:
            self.report({"ERROR"}, "No editable F-curves to simplify")
            return {"CANCELLED"}
        before, after = summary.keys_before, summary.keys_after
        text = (
            f"Simplified {summary.curves} curves: {before} keys to {after} "
            f"({1 - after / max(before, 1):.0%} fewer)"
        )
        if summary.skipped:
            text += f"; left as they were: {'; '.join(summary.skipped)}"
        self.report({"WARNING"} if summary.skipped else {"INFO"}, text)
        return {"FINISHED"}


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
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.mode not in {"OBJECT", "EDIT_LATTICE"}:
            cls.poll_message_set("Only in Object Mode or lattice Edit Mode")
            return False
        if context.active_object is None or context.active_object.type != "LATTICE":
            cls.poll_message_set("The active object must be a lattice")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = _named_or_active_lattice(context, self.lattice)
        if ob is None:
            what = f"'{self.lattice}'" if self.lattice else "The active object"
            self.report({"ERROR"}, f"{what} is not a lattice object")
            return {"CANCELLED"}
        if context.mode == "EDIT_LATTICE":
            # Edit-mode changes reach the data only when edit mode is flushed.
            ob.update_from_editmode()
        # A Spacewarp lattice is checked as its warp evaluates it (the pin solve's
        # and the overlay's interpolation), a plain one as Blender's data says.
        options = warp_options(ob.spacewarp) if is_spacewarp_lattice(ob) else {}
        try:
            lattice = kernel_lattice(ob, context.evaluated_depsgraph_get(), **options)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        thresholds = stretch_thresholds(context)
        cells = cell_stretch(lattice, thresholds)
        if self.select:
            select_points_of_cells(ob, cells.warns)
        total = cells.warns.size
        summary = (
            f"{ob.name}: {int(cells.stretched.sum())} of {total} cells stretched "
            f"(max {cells.max_stretch.max():.2f}x), {int(cells.shrunk.sum())} shrunk "
            f"(min {cells.min_stretch.min():.2f}x), {int(cells.folded.sum())} folded"
        )
        self.report({"WARNING"} if cells.warns.any() else {"INFO"}, summary)
        return {"FINISHED"}


def _warp_lattice_poll(cls: type[bpy.types.Operator], context: bpy.types.Context) -> bool:
    # The contexts Add Pin works from: the lattice active, or its rig or
    # controls (Pose Mode right after Build).
    if spacewarp_lattice(context) is None:
        cls.poll_message_set("Make a Spacewarp lattice active, or select the controls it warps")
        return False
    return True


class SPACEWARP_OT_detect_contacts(bpy.types.Operator):
    """Find every foot's contacts with the ground in the source motion again
    (replaces the list, the edits in it too)"""

    bl_idname = "spacewarp.detect_contacts"
    bl_label = "Detect Contacts"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _warp_lattice_poll(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = spacewarp_lattice(context)
        try:
            contacts = redetect_contacts(context, ob)
        except InputError as error:
            self.report({"ERROR"}, f"Cannot detect contacts: {error}")
            return {"CANCELLED"}
        feet = plant_setup_of(ob).feet
        self.report({"INFO"}, f"{len(contacts)} contacts of {len(feet)} feet")
        return {"FINISHED"}


NO_FEET = "NONE"


def _feet_items(self: bpy.types.Operator, context: bpy.types.Context):
    ob = spacewarp_lattice(context) if context else None
    feet = plant_setup_of(ob).feet if ob is not None else []
    return [(f, f, "") for f in feet] or [(NO_FEET, "(no feet)", "")]


class SPACEWARP_OT_add_contact(bpy.types.Operator):
    """Add a contact of a foot with the ground: the foot is held still from Start to End"""

    bl_idname = "spacewarp.add_contact"
    bl_label = "Add Contact"
    bl_options = {"REGISTER", "UNDO"}

    foot: EnumProperty(name="Foot", items=_feet_items)
    start: IntProperty(name="Start", description="First frame (default: the current one)")
    end: IntProperty(name="End", description="Last frame (default: 10 frames on)")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _warp_lattice_poll(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = spacewarp_lattice(context)
        if self.foot in ("", NO_FEET):
            self.report({"ERROR"}, f"'{ob.name}' has no feet: build it with Keep Feet Planted")
            return {"CANCELLED"}
        frame = context.scene.frame_current
        start = self.start if self.properties.is_property_set("start") else frame
        end = self.end if self.properties.is_property_set("end") else start + 10
        add_contact(ob.spacewarp, self.foot, start, end)
        # Two frames name one span whichever comes first: swapped, and said so.
        swapped = " (Start was after End: swapped them)" if start > end else ""
        first, last = min(start, end), max(start, end)
        self.report({"INFO"}, f"Added a contact of {self.foot} from {first} to {last}{swapped}")
        return {"FINISHED"}


class _RemoveActive:
    """Remove the active item of one of the active lattice's lists."""

    items = ""  # the settings' collection
    active = ""  # its active index
    nothing = ""  # the poll message when it is empty

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not _warp_lattice_poll(cls, context):
            return False
        if not len(getattr(spacewarp_lattice(context).spacewarp, cls.items)):
            cls.poll_message_set(cls.nothing)
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = spacewarp_lattice(context)
        self.remove(ob.spacewarp, getattr(ob.spacewarp, self.active))
        if self.items == "pins":
            solve_live(context, ob)
        return {"FINISHED"}


def _remover(name: str, doc: str, items: str, active: str, remove: Callable[..., object]):
    """An operator class that removes the active item of the lattice's ``items``."""
    noun = name.replace("_", " ")
    return type(
        f"SPACEWARP_OT_remove_{name}",
        (_RemoveActive, bpy.types.Operator),
        {
            "__doc__": doc,
            "bl_idname": f"spacewarp.remove_{name}",
            "bl_label": f"Remove {noun.title()}",
            "bl_options": {"REGISTER", "UNDO"},
            "items": items,
            "active": active,
            "nothing": f"There is no {noun} to remove",
            "remove": staticmethod(remove),
        },
    )


SPACEWARP_OT_remove_contact = _remover(
    "contact",
    "Remove the active contact: the foot is no longer held over its frames",
    "contacts",
    "active_contact",
    remove_contact,
)


def _active_control_label(context: bpy.types.Context) -> str:
    """The active pose bone or object as a control label ("" for none)."""
    bone = context.active_pose_bone
    if bone is not None:
        return f"{bone.id_data.name}:{bone.name}"
    ob = context.active_object
    return ob.name if ob is not None and ob.type != "LATTICE" else ""


class SPACEWARP_OT_add_pin(bpy.types.Operator):
    """Pin the active control at the current frame where it is now (move it there
    first) or at the 3D cursor; Solve Pins then shapes the lattice to meet it"""

    bl_idname = "spacewarp.add_pin"
    bl_label = "Add Pin"
    bl_options = {"REGISTER", "UNDO"}

    lattice: StringProperty(name="Lattice", description="Default: the controls' lattice")
    control: StringProperty(name="Control", description="Default: the active bone or object")
    to_cursor: BoolProperty(name="To 3D Cursor", description="Pin it at the 3D cursor")
    with_rotation: BoolProperty(name="Orientation", description="Pin its orientation too")

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = spacewarp_lattice(context, self.lattice)
        if ob is None:
            return _lattice_missing(self, self.lattice)
        control = self.control or _active_control_label(context)
        try:
            pin = add_pin(context, ob, control, self.to_cursor, self.with_rotation)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        solved = solve_live(context, ob)
        note = f"; {solved.summary()}" if solved is not None else ""
        level = {"WARNING"} if solved is not None and not solved.met else {"INFO"}
        self.report(level, f"Pinned {pin.control} at frame {pin.frame}{note}")
        return {"FINISHED"}


SPACEWARP_OT_remove_pin = _remover(
    "pin",
    "Remove the active pin (the lattice keeps its shape until Solve Pins)",
    "pins",
    "active_pin",
    remove_pin,
)


def _solve_and_report(
    operator: bpy.types.Operator,
    context: bpy.types.Context,
    solve: Callable[[bpy.types.Object], PinReport],
) -> set:
    """Run ``solve(lattice)`` on the operator's lattice and report its PinReport."""
    ob = spacewarp_lattice(context, operator.lattice)
    if ob is None:
        return _lattice_missing(operator, operator.lattice)
    try:
        report = solve(ob)
    except InputError as error:
        operator.report({"ERROR"}, str(error))
        return {"CANCELLED"}
    # A miss, or a lattice narrowed to follow a tight turn (the motion narrower too).
    quiet = report.met and report.narrowing >= 1.0
    operator.report({"INFO"} if quiet else {"WARNING"}, report.summary())
    return {"FINISHED"}


class SPACEWARP_OT_solve_pins(bpy.types.Operator):
    """Shape the lattice so that every pinned control goes where it is pinned:
    the smallest, smoothest change of its points (keyed over time where one
    still lattice cannot meet them all)"""

    bl_idname = "spacewarp.solve_pins"
    bl_label = "Solve Pins"
    bl_options = {"REGISTER", "UNDO"}

    lattice: StringProperty(name="Lattice", description="Default: the controls' lattice")

    def execute(self, context: bpy.types.Context) -> set[str]:
        return _solve_and_report(self, context, lambda ob: solve_lattice(context, ob))


class SPACEWARP_OT_follow_path(bpy.types.Operator):
    """Lay the motion along a curve object as the Curve modifier bends a mesh: the
    lattice is re-laid along the first control's travel, bent along the curve,
    and the control pinned on it (the lattice's earlier shape is replaced)"""

    bl_idname = "spacewarp.follow_path"
    bl_label = "Follow Path"
    bl_options = {"REGISTER", "UNDO"}

    lattice: StringProperty(name="Lattice", description="Default: the controls' lattice")
    curve: StringProperty(name="Curve", description="The curve object to follow")
    control: StringProperty(name="Control", description="Default: the lattice's first control")
    step: IntProperty(
        name="Every",
        description="A pin every this many frames (0: as many as the lattice has points "
        "along the travel)",
        default=0,
        min=0,
    )

    def execute(self, context: bpy.types.Context) -> set[str]:
        def run(ob: bpy.types.Object) -> PinReport:
            path = curve_points(bpy.data.objects.get(self.curve))
            return follow_path(context, ob, path, self.control, self.step)

        return _solve_and_report(self, context, run)


_CLASSES = (
    SPACEWARP_OT_build_lattice,
    SPACEWARP_OT_add_pin,
    SPACEWARP_OT_remove_pin,
    SPACEWARP_OT_solve_pins,
    SPACEWARP_OT_follow_path,
    SPACEWARP_OT_detect_contacts,
    SPACEWARP_OT_add_contact,
    SPACEWARP_OT_remove_contact,
    SPACEWARP_OT_bake,
    SPACEWARP_OT_revert,
    SPACEWARP_OT_apply_layer,
    SPACEWARP_OT_simplify,
    SPACEWARP_OT_check_lattice,
    SPACEWARP_OT_jump_to_frame,
    SPACEWARP_OT_select_control,
    SPACEWARP_OT_make_variations,
    SPACEWARP_OT_save_preset,
    SPACEWARP_OT_load_preset,
)

register, unregister = bpy.utils.register_classes_factory(_CLASSES)
