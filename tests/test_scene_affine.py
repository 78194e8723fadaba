"""Where the lattice moves, rotates or scales the motion as a whole, Keep Keys
writes the animator's own keys mapped exactly: same frames, same handle types,
no key added, exact between frames."""

import numpy as np
import pytest
from scenes import RIGIFY_CONTROLS, build_spacewarp, control_fcurves, source_samples, travel_cycle

from spacewarp_addon.kernel import warp_matrices
from spacewarp_addon.scene.blender.actions import read_keys
from spacewarp_addon.scene.capture.samples import capture
from spacewarp_addon.scene.lattice.lattice_object import kernel_lattice, warp_options, write_points

pytestmark = pytest.mark.blender


def _affine(kind):
    angle = np.radians(25.0) if "rotate" in kind else 0.0
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    scale = 1.3 if "scale" in kind else 1.0
    return scale * rotation, np.array([0.4, -0.25, 0.1])


@pytest.mark.parametrize("travel", [False, True], ids=["in-place", "travelling"])
@pytest.mark.parametrize("kind", ["translate", "translate+scale", "rotate+scale"])
def test_an_affine_warp_keeps_the_keys_and_is_exact_between_frames(rigify_cycle, kind, travel):
    import bpy

    rig = rigify_cycle
    if travel:
        travel_cycle(rig)
    lattice_ob = build_spacewarp(bpy, RIGIFY_CONTROLS)
    rest = kernel_lattice(lattice_ob)
    rest = rest.with_points(rest.rest_points)
    matrix, shift = _affine(kind)
    centre = rest.rest_points.reshape(-1, 3).mean(axis=0)
    write_points(
        lattice_ob, rest.with_points((rest.rest_points - centre) @ matrix.T + centre + shift)
    )
    samples = source_samples(lattice_ob)
    quarters = np.arange(samples.frames[0], samples.frames[-1] + 1e-9, 0.25)
    source = capture(bpy.context, samples.controls, quarters).world_matrices()
    warped = kernel_lattice(lattice_ob, **warp_options(lattice_ob.spacewarp))
    expected = warp_matrices(warped, source.reshape(-1, 4, 4)).matrices
    before = {key: read_keys(fc) for key, fc in control_fcurves(rig, RIGIFY_CONTROLS).items()}

    assert bpy.ops.spacewarp.bake(lattice=lattice_ob.name, mode="KEEP_KEYS") == {"FINISHED"}

    after = {key: read_keys(fc) for key, fc in control_fcurves(rig, RIGIFY_CONTROLS).items()}
    assert after.keys() >= before.keys()
    for key in after.keys() - before.keys():  # a rotation the controls did not have keyed
        assert "rotation" in key[0] and len(after[key]["interpolation"]) <= 2, key
    changed = 0
    for key, keys in before.items():
        np.testing.assert_array_equal(after[key]["co"][0::2], keys["co"][0::2])  # same frames
        for attribute in ("interpolation", "handle_left_type", "handle_right_type"):
            np.testing.assert_array_equal(after[key][attribute], keys[attribute])
        changed += not np.array_equal(after[key]["co"], keys["co"])
    assert changed >= 6
    got = capture(bpy.context, samples.controls, quarters).world_matrices().reshape(-1, 4, 4)
    np.testing.assert_allclose(got[:, :3, 3], expected[:, :3, 3], atol=2e-5)  # metres
    # Axes within float32 round-off (arccos of a float32 rotation is no finer than 0.01 deg).
    np.testing.assert_allclose(got[:, :3, :3], expected[:, :3, :3], atol=2e-6)
