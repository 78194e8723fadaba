"""The warp solver's one cache: which sets of frames it keeps, and that a
solver switching frames (as a live preview does) gives what a fresh one gives."""

import numpy as np
import pytest
from scenes import bend_lattice, bezier_targets, chain_armature

pytestmark = pytest.mark.blender


def test_the_solver_cache_keeps_the_frames_used_last():
    from spacewarp_addon.scene.solve.warp import _SolverCache

    cache = _SolverCache(frames_kept=2)
    whole = cache.at("all")
    one = cache.at((3,))
    assert cache.at("all") is whole  # used again: now the latest
    cache.at((4,))  # a third set drops the one used longest ago
    assert cache.frames_keys == ["all", (4,)]
    assert cache.at((3,)) is not one
    assert cache.frames_keys == [(4,), (3,)]
    with pytest.raises(ValueError, match="at least one"):
        _SolverCache(frames_kept=0)


def test_a_solver_switching_frames_gives_a_fresh_solvers_channels_bit_for_bit(empty_scene):
    import bpy

    from spacewarp_addon.scene.solve.warp import FRAMES_KEPT, Solver

    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 24
    rig = chain_armature(bpy, "Rig", np.random.default_rng(8), bones=4, keys=(1, 12, 24))
    rig.pose.bones["bone1"].lock_location[0] = True  # settled in the chain: bones hang below
    controls = ";".join(f"Rig:bone{i}" for i in range(4))
    assert bpy.ops.spacewarp.build_lattice(controls=controls) == {"FINISHED"}
    lattice = next(ob for ob in bpy.data.objects if ob.type == "LATTICE")
    bend_lattice(lattice, np.random.default_rng(9), amount=0.3)
    samples, targets = bezier_targets(lattice)
    solver = Solver(samples)
    (plan,) = solver.armatures.values()
    assert plan.settle_in_chain  # the settle path is part of what is compared
    for frames in (None, [5], None, [5], [9], [12], [20], [5], None, [9]):
        rows = slice(None) if frames is None else frames
        for achieved in (True, False):
            got = solver.solve(targets[rows], frames, achieved)
            fresh = Solver(samples).solve(targets[rows], frames, achieved)
            for a, b in zip(got, fresh, strict=True):
                np.testing.assert_array_equal(a.channels.components(), b.channels.components())
                np.testing.assert_array_equal(a.change_size.change, b.change_size.change)
                if achieved:
                    np.testing.assert_array_equal(a.achieved, b.achieved)
        assert len(solver._cache.frames_keys) <= FRAMES_KEPT
    assert solver._cache.frames_keys[-1] == (9,)
    moved = [
        s for s in got if np.abs(s.channels.components() - s.original.components()).max() > 1e-4
    ]
    assert moved  # the warp changes channels: the comparison is not of unchanged ones
