"""Cycles stay cycles: Simplify takes only the channels the bake wrote, and a
cyclic curve it simplifies keeps its Cycles modifier, its loop value and slope."""

import numpy as np
import pytest
from scenes import RIGIFY_CONTROLS, build_spacewarp, control_fcurves, travel_cycle

from spacewarp_addon.scene.blender.actions import read_keys
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points

pytestmark = pytest.mark.blender


def _slopes_at_the_loop(fcurve, h=1e-3):
    first = fcurve.keyframe_points[0].co.x
    last = fcurve.keyframe_points[-1].co.x
    before = (fcurve.evaluate(last) - fcurve.evaluate(last - h)) / h
    after = (fcurve.evaluate(first + h) - fcurve.evaluate(first)) / h
    return fcurve.evaluate(first), fcurve.evaluate(last), before, after


def test_simplify_takes_only_the_baked_channels_and_keeps_cycles(rigify_cycle):
    import bpy

    rig = rigify_cycle
    lattice = build_spacewarp(bpy, RIGIFY_CONTROLS)
    rest = kernel_lattice(lattice)
    # A move along world X: only the controls' X locations change.
    write_points(lattice, rest.with_points(rest.rest_points + np.array([0.3, 0.0, 0.0])))
    assert bpy.ops.spacewarp.bake(lattice=lattice.name, mode="ALL_FRAMES") == {"FINISHED"}
    before = {key: read_keys(fc) for key, fc in control_fcurves(rig, RIGIFY_CONTROLS).items()}
    baked = {key for key in before if len(before[key]["interpolation"]) == 49}
    assert baked and all(key[1] == 0 and key[0].endswith("location") for key in baked)

    assert bpy.ops.spacewarp.simplify(scope="LATTICE", lattice=lattice.name) == {"FINISHED"}

    curves = control_fcurves(rig, RIGIFY_CONTROLS)
    for key, keys in before.items():
        after = read_keys(curves[key])
        if key not in baked:  # never touched: identical to the last bit
            for name, values in keys.items():
                np.testing.assert_array_equal(after[name], values, err_msg=f"{key} {name}")
            continue
        assert len(after["interpolation"]) < 49
        fcurve = curves[key]
        assert [m.type for m in fcurve.modifiers] == ["CYCLES"]
        start, end, slope_in, slope_out = _slopes_at_the_loop(fcurve)
        assert abs(start - end) < 1e-6, key
        assert abs(slope_in - slope_out) < 1e-3, key  # no kink at the loop


def _positions(bpy, rig, bones, frames):
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        out.append([np.array(rig.matrix_world @ rig.pose.bones[b].matrix)[:3, 3] for b in bones])
    return np.array(out)  # (F, C, 3)


def test_an_in_place_cycle_stays_a_cycle(rigify_cycle):
    import bpy

    from scenes import bend_lattice

    rig = rigify_cycle
    lattice = build_spacewarp(bpy, RIGIFY_CONTROLS)
    source = _positions(bpy, rig, RIGIFY_CONTROLS, range(1, 61))
    bend_lattice(lattice, np.random.default_rng(80), amount=0.3)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    curves = control_fcurves(rig, RIGIFY_CONTROLS)
    assert any("rotation" in key[0] for key in curves)  # new channels were needed
    for key, fcurve in curves.items():
        assert [m.type for m in fcurve.modifiers] == ["CYCLES"], key
    warped = _positions(bpy, rig, RIGIFY_CONTROLS, range(1, 61))
    # Past the range it repeats: frame 49 + f plays frame 1 + f.
    np.testing.assert_allclose(warped[48:60], warped[0:12], atol=1e-5)

    # And the loop has no kink the source did not have (metres per frame).
    def kink(p):
        return np.linalg.norm((p[49] - p[48]) - (p[48] - p[47]), axis=-1)

    assert (kink(warped) <= kink(source) + 2e-3).all(), (kink(warped), kink(source))


def test_a_travelling_cycle_does_not_jump_past_the_range(rigify_cycle):
    import bpy

    from scenes import bend_lattice

    rig = rigify_cycle
    travel_cycle(rig)
    lattice = build_spacewarp(bpy, RIGIFY_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(81), amount=0.4)
    assert bpy.ops.spacewarp.bake(lattice=lattice.name) == {"FINISHED"}
    warped = _positions(bpy, rig, RIGIFY_CONTROLS, range(1, 60))
    steps = np.linalg.norm(np.diff(warped, axis=0), axis=-1)  # (F-1, C) metres per frame
    inside, past = steps[:47].max(axis=0), steps[47:].max(axis=0)
    assert (past <= inside * 1.5 + 1e-3).all(), (past, inside)
    unrolled = [f for f in control_fcurves(rig, RIGIFY_CONTROLS).values() if not f.modifiers]
    assert unrolled and "cycle unrolled" in lattice.spacewarp.report
    # Revert gives every cycle back.
    assert bpy.ops.spacewarp.revert(lattice=lattice.name) == {"FINISHED"}
    for key, fcurve in control_fcurves(rig, RIGIFY_CONTROLS).items():
        assert [m.type for m in fcurve.modifiers] == ["CYCLES"], key


def test_refitted_keys_keep_their_automatic_handles_where_the_curve_allows(rigify_cycle):
    """A local lift makes the feet's location channels fit handles or refine;
    the animator's keys keep Auto Clamped handles wherever the curve stays
    within tolerance with them (before, every refitted key became Aligned)."""
    import bpy

    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, write_points
    from spacewarp_addon.scene.session import bake

    rig = rigify_cycle
    lattice = build_spacewarp(bpy, RIGIFY_CONTROLS)
    rest = kernel_lattice(lattice)
    grid = rest.rest_points
    t = (grid[..., 1] - grid[..., 1].min()) / rest.box_size[1]
    lifted = grid.copy()
    lifted[..., 2] += 0.15 * rest.box_size[2] * np.exp(-(((t - 0.5) / 0.2) ** 2))
    write_points(lattice, rest.with_displacements(lifted - grid))
    report = bake(bpy.context, lattice, BakeSettings("KEEP_KEYS", "REFINE"))
    refitted = [
        (c.label, f.path, f.index)
        for c in report.controls
        for f in c.channels
        if f.path == "location" and f.method in ("handles", "refine")
    ]
    assert refitted
    curves = control_fcurves(rig, RIGIFY_CONTROLS)
    kept_automatic = 0
    for label, path, index in refitted:
        bone = label.split(":")[1]
        fcurve = curves[(f'pose.bones["{bone}"].{path}', index)]
        kept_automatic += sum(k.handle_left_type == "AUTO_CLAMPED" for k in fcurve.keyframe_points)
    assert kept_automatic > 0
    assert report.curve_position_error <= 1e-3
