"""What an All Frames layer bake spares itself (issue 24's cost goal), checked
to leave every written key as it was: the source read at its own keys without
evaluating it, handle types written only where they are not already right."""

from pathlib import Path

import numpy as np
import pytest

from spacewarp_addon.scene.bake import layer
from spacewarp_addon.scene.blender import compat
from spacewarp_addon.scene.blender.actions import read_keys

pytestmark = pytest.mark.blender

WALK = Path(__file__).parent / "data" / "cmu_12_03_walk.bvh"


def _walk_fcurves(bpy):
    bpy.ops.import_anim.bvh(filepath=str(WALK))
    rig = bpy.context.active_object
    adt = rig.animation_data
    return list(layer._bag(adt.action, adt.action_slot).fcurves)


def test_a_source_read_at_its_own_keys_plays_what_evaluating_it_gives(empty_scene):
    """Mocap keyed on every frame, read at those frames: bit for bit what the
    piecewise cubic evaluates there, zeros of either sign included."""
    import bpy

    fcurves = _walk_fcurves(bpy)
    signed = bpy.data.actions.new("signed zeros")
    slot = signed.slots.new("OBJECT", "signed")
    zeros = compat.ensure_fcurve(compat.ensure_channelbag(signed, slot), "location", 0, "")
    for frame, value in enumerate((0.0, -0.0, 1.5, -0.0, -2.0, 0.0, 0.0), 1):
        zeros.keyframe_points.insert(frame, value)
    read = 0
    for fcurve in [*fcurves, zeros]:
        piece = layer._piecewise(fcurve, cycles=True)
        if piece is None or not len(piece.controls):
            continue
        knots = piece.knots.copy()
        assert layer._play(fcurve, knots).tobytes() == piece.at(knots).tobytes(), fcurve.data_path
        read += 1
    assert read > len(fcurves) // 2  # the clip's curves are piecewise cubics: the shortcut runs


def test_auto_clamped_handles_written_where_they_are_not(empty_scene):
    """Keys of other handle types become Auto Clamped; a curve all Auto Clamped
    already keeps every key attribute bit for bit."""
    import bpy

    fcurves = _walk_fcurves(bpy)
    mixed, kept = fcurves[0], fcurves[1]
    points = mixed.keyframe_points
    points[3].handle_left_type = "VECTOR"
    points[7].handle_right_type = "FREE"
    layer._auto_clamped(points, len(points))
    assert {p.handle_left_type for p in points} == {"AUTO_CLAMPED"}
    assert {p.handle_right_type for p in points} == {"AUTO_CLAMPED"}
    for point in kept.keyframe_points:
        point.handle_left_type = point.handle_right_type = "AUTO_CLAMPED"
    kept.update()
    before = {k: v.tobytes() for k, v in read_keys(kept).items()}
    layer._auto_clamped(kept.keyframe_points, len(kept.keyframe_points))
    assert {k: v.tobytes() for k, v in read_keys(kept).items()} == before
    assert np.isfinite(read_keys(kept)["co"]).all()
