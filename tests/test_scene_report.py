"""The bake's report states the error of the F-curves it wrote, with its unit."""

import sys

import numpy as np
import pytest
from scenes import (
    RIGIFY_CONTROLS,
    bend_lattice,
    build_spacewarp,
    chosen_samples,
    expected_and_actual,
)

from spacewarp_addon.kernel import warp_matrices
from spacewarp_addon.scene.capture.samples import capture
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice

pytestmark = pytest.mark.blender


def test_the_report_is_the_error_of_the_written_curves(rigify_cycle, addon):
    import bpy

    session = sys.modules[addon.__name__ + ".scene.session"]
    bake = sys.modules[addon.__name__ + ".scene.bake.curves"]
    lattice = build_spacewarp(bpy, RIGIFY_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(70), amount=0.35)
    settings = bake.BakeSettings(location_tolerance=0.004)
    # The source between frames as Blender evaluates it (subframes), warped.
    samples = chosen_samples(lattice)
    quarters = np.sort(np.concatenate([samples.frames[:-1] + q for q in (0.25, 0.5, 0.75)]))
    source = capture(bpy.context, samples.controls, quarters).world_matrices()
    shape = kernel_lattice(lattice, interpolation=lattice.spacewarp.interpolation)
    wanted = warp_matrices(shape, source.reshape(-1, 4, 4)).matrices.reshape(source.shape)
    report = session.bake(bpy.context, lattice, settings)
    expected, actual, _, _ = expected_and_actual(bpy, lattice)
    played = capture(bpy.context, samples.controls, quarters).world_matrices()
    # Measured independently: the controls as Blender plays them now, at every
    # frame and every quarter frame.
    at_frames = np.linalg.norm(actual[..., :3, 3] - expected[..., :3, 3], axis=-1).max(axis=0)
    between = np.linalg.norm(played[..., :3, 3] - wanted[..., :3, 3], axis=-1).max(axis=0)
    distance = np.maximum(at_frames, between)
    assert (between > at_frames + 1e-5).any()  # between frames the curves miss more
    for c, control in enumerate(report.controls):
        assert control.curve_position_error == np.float64(control.curve_position_error)
        assert abs(control.curve_position_error - distance[c]) <= 2e-6 + 0.002 * distance[c]
        assert control.between_frames
    assert "at frames and quarter frames" in report.summary()
    assert report.curve_position_error > 1e-4  # the curves really miss a little
    assert report.curve_position_error <= 0.004 * 1.001
    worst = report.length(report.curve_position_error)
    assert worst.endswith("mm") and worst in report.summary()
    assert max(c.max_position_error for c in report.controls) < 1e-9  # the solve itself is exact


def test_warnings_from_the_cache_are_the_callers_own(rigify_cycle, addon):
    import bpy

    overlay_data = sys.modules[addon.__name__ + ".scene.diagnostics.warnings"]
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


def test_every_frame_bakes_say_they_were_measured_at_frames(rigify_cycle, addon):
    import bpy

    session = sys.modules[addon.__name__ + ".scene.session"]
    bake = sys.modules[addon.__name__ + ".scene.bake.curves"]
    lattice = build_spacewarp(bpy, RIGIFY_CONTROLS)
    bend_lattice(lattice, np.random.default_rng(72), amount=0.35)
    report = session.bake(bpy.context, lattice, bake.BakeSettings(mode="ALL_FRAMES"))
    # A key on every frame: between frames the curves play as Blender's own
    # interpolation of the warped motion; nothing is captured between them.
    assert not any(c.between_frames for c in report.controls)
    assert "deg at frames)" in report.summary()
    simplified = session.bake(
        bpy.context, lattice, bake.BakeSettings(mode="ALL_FRAMES", simplify=True)
    )
    assert all(c.between_frames for c in simplified.controls if c.channels_written)
    assert "at frames and quarter frames" in simplified.summary()
