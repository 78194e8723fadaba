"""The bake's report states the error of the F-curves it wrote, with its unit."""

import sys

import numpy as np
from scenes import RIGIFY_CONTROLS, bend_lattice, build_spacewarp, expected_and_actual


def test_the_report_is_the_error_of_the_written_curves(rigify_cycle, addon):
    import bpy

    session = sys.modules[addon.__name__ + ".scene.session"]
    bake = sys.modules[addon.__name__ + ".scene.bake"]
    lattice = build_spacewarp(bpy, RIGIFY_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(70), amount=0.35)
    settings = bake.BakeSettings(location_tolerance=0.004)
    report = session.bake(bpy.context, lattice, settings)
    expected, actual, _, _ = expected_and_actual(bpy, lattice)
    # Measured independently: the controls as Blender plays them now, at every frame.
    distance = np.linalg.norm(actual[..., :3, 3] - expected[..., :3, 3], axis=-1).max(axis=0)
    for c, control in enumerate(report.controls):
        assert control.curve_position_error == np.float64(control.curve_position_error)
        assert abs(control.curve_position_error - distance[c]) <= 2e-6 + 0.01 * distance[c]
    assert report.curve_position_error > 1e-4  # the curves really miss a little
    assert report.curve_position_error <= 0.004 * 1.001
    worst = report.length(report.curve_position_error)
    assert worst.endswith("mm") and worst in report.summary()
    assert max(c.max_position_error for c in report.controls) < 1e-9  # the solve itself is exact


def test_warnings_from_the_cache_are_the_callers_own(rigify_cycle, addon):
    import bpy

    overlay_data = sys.modules[addon.__name__ + ".scene.overlay_data"]
    kernel = sys.modules[addon.__name__ + ".kernel"]
    lattice = build_spacewarp(bpy, RIGIFY_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(71), amount=0.6)
    thresholds = kernel.StretchThresholds()
    first = overlay_data.control_warnings(bpy.context, lattice, thresholds)
    assert first  # a strong bend warns somewhere
    expected = [dict(w) for w in first]
    first.append({"kind": "locked", "control": "rig:torso", "frames": []})  # as the batch does
    first[0]["frames"] = []
    assert overlay_data.control_warnings(bpy.context, lattice, thresholds) == expected
