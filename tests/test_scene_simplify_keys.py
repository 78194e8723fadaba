"""Simplify on real F-curves: few keys, within the bound, no turning point the
source does not have (as Blender plays the written keys), and a constant
curve that holds its ends kept as one key."""

import numpy as np
import pytest
from conftest import ROOT
from turns import turning_points

pytestmark = pytest.mark.blender

SOCCER = ROOT / "tests" / "data" / "cmu_10_01_soccer_kick.bvh"

#: Keys simplify kept on the first 60 frames of the soccer kick (every channel
#: that moves, 0.01 units per channel: 54 curves, 3,240 keys in); with the turn
#: limiter applied after unconstrained fits it kept 310 and added 2 turning points;
#: with least-squares segments within the limits 317.
SOCCER_KEYS = 296


def _clip_curves(bpy, frames=60):
    from spacewarp_addon.scene.blender.actions import channelbag, key_values

    bpy.ops.import_anim.bvh(filepath=str(SOCCER))
    rig = bpy.context.active_object
    curves = []
    for fc in channelbag(rig, create=False).fcurves:
        keys = key_values(fc)
        for i in reversed(range(len(keys))):
            if keys[i, 0] > frames:
                fc.keyframe_points.remove(fc.keyframe_points[i], fast=True)
        fc.update()
        if np.ptp(key_values(fc)[:, 1]) > 1e-4:
            curves.append(fc)
    return curves


def test_simplify_on_a_real_clip_adds_no_turning_point(empty_scene):
    import bpy

    from spacewarp_addon.kernel.curves import TURN_SHARE
    from spacewarp_addon.scene.bake.simplify import sample_frames, simplify_fcurve
    from spacewarp_addon.scene.blender.actions import key_values, sample

    tolerance = 0.01
    curves = _clip_curves(bpy)
    references = []
    for fc in curves:
        keys = key_values(fc)
        frames = sample_frames(keys[0, 0], keys[-1, 0])
        references.append((frames, sample(fc, frames)))
    added = 0
    for fc, (frames, source) in zip(curves, references, strict=True):
        simplify_fcurve(fc, tolerance)
        played = sample(fc, frames)
        assert np.abs(played - source).max() <= tolerance * (1 + 1e-3) + 1e-6
        band = max(TURN_SHARE * tolerance, 1e-6 * max(1.0, np.abs(source).max()))
        added += max(0, turning_points(played, band) - turning_points(source, band))
    assert added == 0
    assert sum(len(fc.keyframe_points) for fc in curves) <= SOCCER_KEYS


def _flat_curve(bpy, values, frames):
    from spacewarp_addon.scene.blender import compat
    from spacewarp_addon.scene.blender.actions import channelbag, rewrite_range

    ob = bpy.data.objects.new("probe", None)
    bpy.context.scene.collection.objects.link(ob)
    ob.animation_data_create()
    fcurve = compat.ensure_fcurve(channelbag(ob, create=True), "location", 0)
    rewrite_range(fcurve, np.asarray(frames, float), np.asarray(values, float), -1e9, 1e9)
    return fcurve


def test_a_constant_curve_that_holds_its_ends_is_one_key(empty_scene):
    import bpy

    from spacewarp_addon.scene.bake.simplify import simplify_fcurve

    frames = np.arange(1, 41)
    wobble = 2.0 + 0.003 * np.sin(frames)  # within 0.01 of its middle
    fcurve = _flat_curve(bpy, wobble, frames)
    result = simplify_fcurve(fcurve, 0.01)
    assert result.keys_after == len(fcurve.keyframe_points) == 1
    played = np.array([fcurve.evaluate(f) for f in np.linspace(-5, 50, 221)])
    assert np.abs(played - 2.0).max() <= 0.0031

    # Beyond its ends it does not hold its values: two keys at least, as before.
    for setup in ("linear", "modifier", "range"):
        fcurve = _flat_curve(bpy, wobble, frames)
        first, last = None, None
        if setup == "linear":
            fcurve.extrapolation = "LINEAR"
        elif setup == "modifier":
            fcurve.modifiers.new("NOISE").strength = 0.0
        else:
            first, last = 5, 30  # keys stay outside the range
        simplify_fcurve(fcurve, 0.01, first, last)
        kept = np.array([k.co[0] for k in fcurve.keyframe_points])
        assert ((kept >= (first or 1)) & (kept <= (last or 40))).sum() >= 2, setup
        played = np.array([fcurve.evaluate(f) for f in np.linspace(1, 40, 157)])
        assert np.abs(played - np.interp(np.linspace(1, 40, 157), frames, wobble)).max() < 0.011
