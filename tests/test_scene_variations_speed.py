"""What variations do once instead of once per variation: the Solver of the
captured motion is made by the first bake and reused by the others, and every
variation's keys stay those it gets baked alone, bit for bit; Keep Keys
measures its curves with the same F-curve evaluations as ``actions.evaluate``."""

import numpy as np
import pytest

pytestmark = pytest.mark.blender


def _keys(action) -> dict:
    from bpy_extras.anim_utils import action_get_channelbag_for_slot

    from spacewarp_addon.scene.blender.actions import read_keys

    bag = action_get_channelbag_for_slot(action, action.slots[0])
    return {(fc.data_path, fc.array_index): read_keys(fc) for fc in bag.fcurves}


def _made_keys(bpy, made) -> list[dict]:
    return [_keys(bpy.data.actions[next(iter(v.actions.values()))]) for v in made]


def test_variations_share_one_solver_and_keep_their_keys_to_the_bit(empty_scene, monkeypatch):
    import bpy

    from scenes import build_spacewarp, chain_armature

    from spacewarp_addon.scene import session
    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.variations import make_variations

    # Keys every 8 frames: Keep Keys fits handles (the banded solves) here.
    chain_armature(bpy, "rig", np.random.default_rng(4), keys=(1, 9, 17, 25))
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 25
    lattice = build_spacewarp(bpy, ["bone0", "bone2"])
    made_solvers = []

    class CountedSolver(session.Solver):
        def __init__(self, samples):
            made_solvers.append(samples)
            super().__init__(samples)

    monkeypatch.setattr(session, "Solver", CountedSolver)
    settings = BakeSettings()
    three = make_variations(bpy.context, lattice, 3, seed=3, amount=0.05, settings=settings)
    assert len(made_solvers) == 1  # one for the three bakes
    methods = {f.method for v in three for c in v.report.controls for f in c.channels}
    assert methods & {"handles", "refine"}, methods  # the fits ran, not only kept values
    together = _made_keys(bpy, three)
    for v in three:
        bpy.data.actions[next(iter(v.actions.values()))].name += ".together"
    # Each alone (its seed: variation n of seed 3 is seed 3 + n - 1): its own solver.
    for number in (1, 3):
        alone = make_variations(
            bpy.context, lattice, 1, seed=3 + number - 1, amount=0.05, settings=settings
        )
        (keys,) = _made_keys(bpy, alone)
        bpy.data.actions[next(iter(alone[0].actions.values()))].name += f".alone{number}"
        assert keys.keys() == together[number - 1].keys()
        for channel, attributes in keys.items():
            for name, values in attributes.items():
                np.testing.assert_array_equal(
                    values, together[number - 1][channel][name], err_msg=f"{channel} {name}"
                )
    assert len(made_solvers) == 3
    assert not np.array_equal(
        together[0][('pose.bones["bone0"].location', 0)]["co"],
        together[2][('pose.bones["bone0"].location', 0)]["co"],
    )  # the variations differ: the keys compared are not all the source's


def test_keep_keys_measures_as_actions_evaluate(empty_scene):
    import bpy

    from bpy_extras.anim_utils import action_get_channelbag_for_slot
    from scenes import chain_armature

    from spacewarp_addon.scene.bake._keyfit import measured
    from spacewarp_addon.scene.blender.actions import evaluate

    rig = chain_armature(bpy, "rig", np.random.default_rng(2), keys=(1, 5, 12, 25))
    action = rig.animation_data.action
    bag = action_get_channelbag_for_slot(action, action.slots[0])
    samples = np.linspace(-3.0, 30.0, 133)  # beyond the keys too
    for fcurve in bag.fcurves:
        wanted = np.cos(samples)
        error, values = measured(fcurve, samples, wanted)
        reference = evaluate(fcurve, samples)
        np.testing.assert_array_equal(values, reference)
        assert error == float(np.abs(reference - wanted).max())
    fcurve = bag.fcurves[0]
    fcurve.modifiers.new("CYCLES")  # as Blender plays it: modifiers included
    _, cycled = measured(fcurve, samples, np.zeros(len(samples)))
    np.testing.assert_array_equal(cycled, evaluate(fcurve, samples))
    assert not np.array_equal(cycled, evaluate(fcurve, np.clip(samples, 1, 25)))


def test_the_rotation_refit_takes_what_the_fits_measured_as_the_curves_play(
    empty_scene, monkeypatch
):
    import bpy

    from scenes import build_spacewarp, chain_armature

    from spacewarp_addon.scene.bake import curves
    from spacewarp_addon.scene.bake.curves import BakeSettings
    from spacewarp_addon.scene.variations import make_variations

    chain_armature(bpy, "rig", np.random.default_rng(6), keys=(1, 7, 13, 19, 25))
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 25
    lattice = build_spacewarp(bpy, ["bone0", "bone1", "bone2"])
    checked = []
    original = curves._rotation_error

    def both(solution, fcurves, frames, fits=None):
        fitted = original(solution, fcurves, frames, fits)
        evaluated = original(solution, fcurves, frames)  # every curve evaluated again
        checked.append((fitted, evaluated, bool(fits)))
        return fitted

    monkeypatch.setattr(curves, "_rotation_error", both)
    make_variations(bpy.context, lattice, 2, seed=1, amount=0.08, settings=BakeSettings())
    assert checked and all(with_fits for _, _, with_fits in checked)
    for fitted, evaluated, _ in checked:
        assert fitted == evaluated
    assert max(e for _, e, _ in checked) > 0.0
