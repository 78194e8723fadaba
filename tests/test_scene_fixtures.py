"""The tests' own scenes move as an animator's rig does: the hips stay above the
feet, the feet stand on the ground and step, the torso travels with them. Every
hand-keyed Rigify scene of scenes.py and every BVH clip of tests/data, read in
Blender (world matrices after frame_set) at every frame."""

import numpy as np
import pytest
from conftest import DATA
from scenes import BVH_CLIPS, RIGIFY_LEGS, hips_and_feet, mirrored

pytestmark = pytest.mark.blender

#: The hips above the lowest foot, at least this share of the legs' length.
LOWEST_HIPS = 0.5


def _assert_hips_above_feet(hips, heads, lowest, length):
    """Hips at least half a leg above the lowest foot point and above every
    ankle (the foot bones' heads), at every frame."""
    above = hips[:, 2] - lowest.min(axis=1)
    assert above.min() >= LOWEST_HIPS * length, (above.argmin(), above.min() / length)
    over_ankles = hips[:, 2] - heads[..., 2].max(axis=1)
    assert over_ankles.min() > 0, (over_ankles.argmin(), over_ankles.min() / length)


@pytest.mark.parametrize("scene", ["rigify_walk", "rigify_steps", "rigify_cycle"])
def test_the_rigify_scenes_walk_on_the_ground_below_their_hips(request, scene):
    import bpy

    rig = request.getfixturevalue(scene)
    frames = range(bpy.context.scene.frame_start, bpy.context.scene.frame_end + 1)
    hips, heads, lowest, length = hips_and_feet(bpy, rig, RIGIFY_LEGS, frames)
    _assert_hips_above_feet(hips, heads, lowest, length)
    # The ground is Z = 0: a foot stands on it at every frame, none sinks into
    # it, and each lifts off it to step.
    assert np.abs(lowest.min(axis=1)).max() < 0.005 * length
    assert lowest.min() > -0.005 * length
    assert (lowest.max(axis=0) > 0.05 * length).all(), lowest.max(axis=0) / length
    # The hips travel with the feet: over the middle of them, within half a leg.
    middle = heads[..., :2].mean(axis=1)
    apart = np.linalg.norm(hips[:, :2] - middle, axis=1)
    assert apart.max() < 0.5 * length, apart.max() / length
    travel = np.linalg.norm(hips[-1, :2] - hips[0, :2])
    if scene != "rigify_cycle":  # an in-place cycle: its feet slide back as on a treadmill
        assert travel > length, travel
        # A foot on the ground stands still there (but for the IK solver's
        # tenths of a millimetre), half of the time.
        on_ground = lowest < 0.001 * length
        both = on_ground[1:] & on_ground[:-1]
        slide = np.linalg.norm(np.diff(heads[..., :2], axis=0), axis=-1)[both]
        assert slide.max() < 0.001 * length, slide.max() / length
        assert (on_ground.mean(axis=0) > 0.45).all(), on_ground.mean(axis=0)


def _import(bpy, clip, up):
    bpy.ops.wm.read_homefile(use_empty=True)
    forward = "-Z" if up == "Y" else "Y"
    bpy.ops.import_anim.bvh(
        filepath=str(DATA / clip), update_scene_fps=True, axis_up=up, axis_forward=forward
    )
    rig = bpy.context.active_object
    first, last = rig.animation_data.action.frame_range
    return rig, range(int(first), int(last) + 1)


@pytest.mark.parametrize(
    ("clip", "up", "leg"), BVH_CLIPS, ids=[c[0].removesuffix(".bvh") for c in BVH_CLIPS]
)
def test_the_bvh_clips_stand_on_their_feet(addon, clip, up, leg):
    import bpy

    rig, frames = _import(bpy, clip, up)
    hips, heads, lowest, length = hips_and_feet(bpy, rig, [leg, mirrored(leg)], frames)
    _assert_hips_above_feet(hips, heads, lowest, length)
    # The clip's ground is where its feet stand lowest (not every clip stands on
    # Z = 0): each foot comes down to it, and a foot is near it (a tenth of a
    # leg) at least a third of the time.
    ground = lowest.min()
    low = lowest - ground
    assert (low.min(axis=0) < 0.05 * length).all(), low.min(axis=0) / length
    standing = low.min(axis=1) < 0.1 * length
    assert standing.mean() > 1 / 3, standing.mean()  # Rokoko's dance: 0.4, jumping
