"""Crowd variations through the batch command and the operator: distinct,
reproducible from their seed, within the stretch limits, the source untouched."""

import json

import numpy as np
import pytest
from conftest import ROOT, WALK, batch

pytestmark = pytest.mark.blender


def _action_keys(bpy, action):
    from bpy_extras.anim_utils import action_get_channelbag_for_slot

    bag = action_get_channelbag_for_slot(action, action.slots[0])
    out = {}
    for fc in bag.fcurves:
        keys = np.empty(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", keys)
        out[(fc.data_path, fc.array_index)] = keys
    return out


def test_twenty_variations_are_distinct_reproducible_and_within_the_limits(tmp_path, addon):
    import bpy

    args = ["--frames", "2:40", "--bake", "all-frames", "--amount", "0.015"]
    result = batch(WALK, "--variations", 20, "--seed", 7, *args, "-o", tmp_path / "crowd.blend",
                   "--report", tmp_path / "crowd.json")  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads((tmp_path / "crowd.json").read_text())
    variations = report["variations"]
    assert [v["number"] for v in variations] == list(range(1, 21))
    assert [v["seed"] for v in variations] == list(range(7, 27))
    for v in variations:
        assert v["max_stretch"] <= 1.15 and not v["warnings"]
    again = batch(WALK, "--variations", 1, "--seed", 19, *args, "-o", tmp_path / "one.blend")
    assert again.returncode == 0, again.stderr[-3000:]

    bpy.ops.wm.open_mainfile(
        filepath=str(tmp_path / "crowd.blend"), load_ui=False, use_scripts=False
    )
    rig = next(ob for ob in bpy.data.objects if ob.type == "ARMATURE")
    source = rig.animation_data.action
    names = [v["actions"][rig.name] for v in variations]
    assert names[0].endswith(".var01") and names[-1].endswith(".var20")
    keys = [_action_keys(bpy, bpy.data.actions[name]) for name in names]
    hips = ('pose.bones["Hips"].location', 0)
    paths = [('pose.bones["Hips"].location', i) for i in range(3)]
    tracks = np.array([np.concatenate([k[p][1::2] for p in paths]) for k in keys])
    distances = np.abs(tracks[:, None] - tracks[None]).max(axis=-1)
    assert distances[~np.eye(20, dtype=bool)].min() > 1e-4  # every one its own (scene units)
    untouched = _action_keys(bpy, source)
    assert not np.array_equal(untouched[hips], keys[0][hips])
    thirteenth = keys[12]
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "one.blend"), load_ui=False, use_scripts=False)
    one = _action_keys(bpy, bpy.data.actions[names[0]])
    for key, values in one.items():  # seed 19 is variation 13 of seed 7
        np.testing.assert_array_equal(values, thirteenth[key])


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--variations", "0"], "expected 1 to 1000"),
        (["--variations", "3", "--amount", "0.9"], "at most 0.5"),
        (["--variations", "3", "--amount", "-1"], "more than 0"),
        (
            ["--amount", "0.1", "--preset", str(ROOT / "demo" / "curve_walk.json")],
            "goes with --variations",
        ),
    ],
)
def test_bad_variation_options_are_bad_input(tmp_path, extra, message):
    result = batch(WALK, *extra, "-o", tmp_path / "o.blend")
    assert result.returncode == 2, result.stderr[-2000:]
    assert message in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "o.blend").exists()


def test_make_variations_from_the_panel(rigify_cycle):
    import bpy

    from scenes import RIGIFY_CONTROLS, build_spacewarp, fcurve_snapshot

    rig = rigify_cycle
    lattice = build_spacewarp(bpy, RIGIFY_CONTROLS)
    before = fcurve_snapshot(rig)
    source = rig.animation_data.action
    assert bpy.ops.spacewarp.make_variations(lattice=lattice.name, count=3, seed=4) == {"FINISHED"}
    assert rig.animation_data.action == source
    after = fcurve_snapshot(rig)
    for key, keys in before.items():
        np.testing.assert_array_equal(after[key], keys)
    made = [a for a in bpy.data.actions if a.name.endswith(("var01", "var02", "var03"))]
    assert sorted(a.name[-5:] for a in made) == ["var01", "var02", "var03"]
    assert all(a.use_fake_user for a in made)
