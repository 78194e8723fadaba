"""The add-on in real Blender: registration, the Check Lattice operator, the panel."""

import numpy as np
import pytest
from conftest import ADDON_MODULE, PanelRecorder

from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

pytestmark = pytest.mark.blender

CLASSES = (
    "SPACEWARP_OT_build_lattice",
    "SPACEWARP_OT_bake",
    "SPACEWARP_OT_check_lattice",
    "VIEW3D_PT_spacewarp",
)


def _registered(bpy):
    found = {name: hasattr(bpy.types, name) for name in CLASSES}
    found["Object.spacewarp"] = "spacewarp" in bpy.types.Object.bl_rna.properties
    return found


def test_register_unregister_register_leaves_nothing_behind(addon):
    import bpy

    import addon_utils

    assert addon.__name__ == ADDON_MODULE
    assert all(_registered(bpy).values())
    assert ADDON_MODULE in bpy.context.preferences.addons
    addon_utils.disable(ADDON_MODULE, default_set=True)
    assert not any(_registered(bpy).values())
    assert ADDON_MODULE not in bpy.context.preferences.addons
    assert not hasattr(bpy.ops.spacewarp, "check_lattice") or not _operator_exists(bpy)
    addon_utils.enable(ADDON_MODULE, default_set=True, handle_error=_raise)
    assert all(_registered(bpy).values())
    prefs = bpy.context.preferences.addons[ADDON_MODULE].preferences
    # Defaults that warn where feet visibly slide (1.15x, 0.87x).
    assert prefs.shrink_threshold == pytest.approx(0.87)
    assert prefs.stretch_threshold == pytest.approx(1.15)


def _raise(error):
    raise error


def _operator_exists(bpy):
    try:
        bpy.ops.spacewarp.check_lattice.get_rna_type()
    except KeyError:
        return False
    return True


def _lattice(bpy, scale_x=1.0):
    data = bpy.data.lattices.new("Cage")
    ob = bpy.data.objects.new("Cage", data)
    bpy.context.scene.collection.objects.link(ob)
    data.points_u = data.points_v = data.points_w = 3
    for axis in "uvw":  # cells then stretch independently of each other
        setattr(data, f"interpolation_type_{axis}", "KEY_LINEAR")
    bpy.context.view_layer.objects.active = ob
    if scale_x != 1.0:
        rest = kernel_lattice(ob)
        points = rest.rest_points.copy()
        points[2, :, :, 0] *= scale_x  # stretch the +X half of the cage
        write_points(ob, rest.with_points(points))
    return ob


def _co_deform(ob):
    flat = np.empty(len(ob.data.points) * 3, dtype=np.float32)
    ob.data.points.foreach_get("co_deform", flat)
    return flat


def test_check_lattice_reports_stretched_cells_and_selects_their_points(empty_scene):
    import bpy

    ob = _lattice(bpy, scale_x=6.0)
    before = _co_deform(ob)
    result = bpy.ops.spacewarp.check_lattice(select=True)
    assert result == {"FINISHED"}
    selected = np.zeros(len(ob.data.points), dtype=bool)
    ob.data.points.foreach_get("select", selected)
    # Cells of the +X half are stretched: points with u index 1 and 2 are selected.
    u_index = np.arange(len(ob.data.points)) % 3
    np.testing.assert_array_equal(selected, u_index >= 1)
    np.testing.assert_array_equal(_co_deform(ob), before)


def test_check_lattice_with_prefs_thresholds(empty_scene, addon):
    import bpy

    ob = _lattice(bpy, scale_x=6.0)
    prefs = bpy.context.preferences.addons[ADDON_MODULE].preferences
    default = prefs.stretch_threshold
    prefs.stretch_threshold = 50.0
    try:
        assert bpy.ops.spacewarp.check_lattice(select=True) == {"FINISHED"}
    finally:
        prefs.stretch_threshold = default
    selected = np.zeros(len(ob.data.points), dtype=bool)
    ob.data.points.foreach_get("select", selected)
    assert not selected.any()


def test_check_lattice_poll_explains_itself(empty_scene):
    import bpy

    empty = bpy.data.objects.new("Empty", None)
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.view_layer.objects.active = empty
    assert not bpy.ops.spacewarp.check_lattice.poll()
    with pytest.raises(RuntimeError, match="active object must be a lattice"):
        bpy.ops.spacewarp.check_lattice()


def test_check_lattice_refuses_a_flat_lattice_and_changes_nothing(empty_scene):
    import bpy

    ob = _lattice(bpy)
    ob.data.points_w = 1
    before = _co_deform(ob)
    with pytest.raises(RuntimeError, match="at least 2"):
        bpy.ops.spacewarp.check_lattice()
    np.testing.assert_array_equal(_co_deform(ob), before)


def test_check_lattice_names_a_missing_lattice(empty_scene):
    import bpy

    _lattice(bpy)
    with pytest.raises(RuntimeError, match="'Nope' is not a lattice"):
        bpy.ops.spacewarp.check_lattice(lattice="Nope")


def test_panel_offers_the_check_for_a_lattice_and_explains_otherwise(empty_scene):
    import bpy

    panel_type = bpy.types.VIEW3D_PT_spacewarp
    assert (panel_type.bl_space_type, panel_type.bl_region_type) == ("VIEW_3D", "UI")
    assert panel_type.bl_category == "Spacewarp"
    draw = panel_type.draw

    without = PanelRecorder()
    draw(without, bpy.context)
    assert ("label", "Select the controls to warp, or a lattice") in without.calls
    assert not [c for c in without.calls if c[0] == "operator"]

    prop = bpy.data.objects.new("Prop", None)
    bpy.context.scene.collection.objects.link(prop)
    prop.keyframe_insert("location", frame=1)
    prop.location = (1, 0, 0)
    prop.keyframe_insert("location", frame=10)
    prop.select_set(True)
    selected = PanelRecorder()
    draw(selected, bpy.context)
    assert ("operator", "spacewarp.build_lattice") in selected.calls

    _lattice(bpy)
    with_lattice = PanelRecorder()
    draw(with_lattice, bpy.context)
    assert ("operator", "spacewarp.check_lattice") in with_lattice.calls
    assert ("label", "Cage: 3 x 3 x 3") in with_lattice.calls

    bpy.context.scene.frame_end = 10
    assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
    warp = PanelRecorder()
    draw(warp, bpy.context)
    assert ("operator", "spacewarp.bake") in warp.calls
    assert ("label", "Prop") in warp.calls


def test_build_starts_from_the_preferences(empty_scene, addon):
    import bpy

    prefs = bpy.context.preferences.addons[ADDON_MODULE].preferences
    prefs.resolution = (3, 5, 2)
    prefs.interpolation = "LINEAR"
    try:
        prop = bpy.data.objects.new("Prop", None)
        bpy.context.scene.collection.objects.link(prop)
        prop.keyframe_insert("location", frame=1)
        prop.location = (1, 2, 0)
        prop.keyframe_insert("location", frame=10)
        bpy.context.scene.frame_end = 10
        assert bpy.ops.spacewarp.build_lattice(controls="Prop") == {"FINISHED"}
        lattice = bpy.context.active_object
        assert tuple(lattice.spacewarp.resolution) == (3, 5, 2)
        assert lattice.spacewarp.interpolation == "LINEAR"
        # A script's explicit values win over the preferences.
        assert bpy.ops.spacewarp.build_lattice(controls="Prop", interpolation="BSPLINE") == {
            "FINISHED"
        }
        assert bpy.context.active_object.spacewarp.interpolation == "BSPLINE"
    finally:
        prefs.resolution = (4, 4, 4)
        prefs.interpolation = "BEZIER"


def test_check_lattice_warns_at_a_stretch_that_makes_feet_slide(empty_scene):
    import bpy

    ob = _lattice(bpy, scale_x=1.0)
    for point in ob.data.points:
        point.co_deform = (point.co[0] * 1.6, point.co[1], point.co[2])  # 1.6x along X
    assert bpy.ops.spacewarp.check_lattice(select=True) == {"FINISHED"}
    selected = np.zeros(len(ob.data.points), dtype=bool)
    ob.data.points.foreach_get("select", selected)
    assert selected.all()  # every cell is stretched 1.6x: every one warns
