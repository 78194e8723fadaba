"""The chain solve's named types: its targets, its settling and its cache
(kept per plan, and giving what a fresh solve gives, bit for bit)."""

import numpy as np

from spacewarp_addon.kernel.channels import (
    BoneRest,
    ChainCache,
    ChainTargets,
    Channels,
    Settling,
    basis_to_pose,
    compose_basis,
    parent_transform,
    solve_chain,
    with_offsets,
)


def _rest(rng, parent=-1, **settings) -> BoneRest:
    matrix = np.eye(4)
    matrix[:3, 3] = rng.normal(size=3)
    return BoneRest(matrix, parent, **settings)


def _chain(frames=6):
    """Five bones: a root, a targeted child, a rider on it (full inheritance),
    a targeted bone below the rider, and a sibling that drops its parent's
    scale; their bases (F, 5, 4, 4) and captured poses (F, 5, 4, 4)."""
    rng = np.random.default_rng(3)
    rests = with_offsets([
        _rest(rng),
        _rest(rng, 0),
        _rest(rng, 1),
        _rest(rng, 2),
        _rest(rng, 1, inherit_scale="NONE"),
    ])  # fmt: skip
    quat = rng.normal(size=(frames * 5, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    loc = rng.normal(scale=0.3, size=(frames * 5, 3))
    scale = rng.uniform(0.8, 1.2, size=(frames * 5, 1)).repeat(3, axis=1)
    basis = compose_basis(Channels(loc, quat, scale, "QUATERNION")).reshape(frames, 5, 4, 4)
    old = np.empty_like(basis)
    for i, rest in enumerate(rests):
        p = rest.parent
        parent = (rests[p].matrix_local, old[:, p]) if p >= 0 else (None, None)
        old[:, i] = basis_to_pose(parent_transform(rest, *parent, frames), basis[:, i])
    return rests, basis, old


def _targets(old, shift) -> ChainTargets:
    moved = {}
    for bone in (1, 3):
        target = old[:, bone].copy()
        target[:, :3, 3] += shift
        moved[bone] = target
    return ChainTargets.of(moved)


def test_a_cached_solve_gives_a_fresh_solve_bit_for_bit_and_keeps_one_plan_per_key():
    rests, _, old = _chain()
    cache = ChainCache()
    near, far = _targets(old, (0.1, 0.0, -0.2)), _targets(old, (-0.4, 0.3, 0.2))
    for targets in (near, far, near):
        got = solve_chain(rests, old, targets, cache=cache)
        fresh = solve_chain(rests, old, targets)
        for a, b in zip(got, fresh, strict=True):
            np.testing.assert_array_equal(a, b)
    assert len(cache) == 1  # the same targeted bones, the same plan
    lean = solve_chain(rests, old, near, cache=cache, poses_of=frozenset())
    assert len(cache) == 2  # poses asked for are part of the key
    np.testing.assert_array_equal(lean[1][:, [1, 3]], got[1][:, [1, 3]])
    assert np.isnan(lean[1][:, 2]).all()  # a rider gets no basis when no pose is asked for
    settling = Settling(lambda bones, bases: bases, frozenset({1}))
    solve_chain(rests, old, near, settling, cache)
    assert len(cache) == 3  # the bones reached exactly are part of it too


def test_a_settled_parent_carries_its_rider_and_the_bone_below_still_reaches_its_target():
    rests, basis, old = _chain()
    targets = _targets(old, (0.3, -0.2, 0.1))
    calls = []

    def refuse(bones, bases):
        """Bone 1 may not move: it keeps its captured basis."""
        calls.append(list(bones))
        out = bases.copy()
        out[:, [j for j, b in enumerate(bones) if b == 1]] = basis[:, [1]]
        return out

    new_pose, new_basis = solve_chain(rests, old, targets, Settling(refuse, frozenset({1})))
    assert any(1 in bones for bones in calls)
    np.testing.assert_allclose(new_pose[:, 1], old[:, 1], atol=1e-12)  # settled: not moved
    np.testing.assert_allclose(new_pose[:, 2], old[:, 2], atol=1e-12)  # its rider with it
    np.testing.assert_array_equal(new_pose[:, 3], targets.poses[:, 1])  # reached exactly
    np.testing.assert_allclose(new_basis[:, 4], basis[:, 4], atol=1e-12)  # keeps its channels
    # Unsettled, bone 1 reaches its target and the rider moves with it.
    free_pose, _ = solve_chain(rests, old, targets)
    np.testing.assert_allclose(free_pose[:, 1], targets.poses[:, 0], atol=1e-12)
    assert np.abs(free_pose[:, 2, :3, 3] - old[:, 2, :3, 3]).max() > 0.1


def test_settling_names_the_bones_reached_exactly_and_targets_stack_either_way():
    def keep(bones, bases):
        return bases

    assert Settling(keep).exact((1, 3)) == frozenset()  # all may settle
    assert Settling(keep, frozenset({1})).exact((1, 3)) == frozenset({3})
    _, _, old = _chain()
    by_dict = ChainTargets.of({3: old[:, 3], 1: old[:, 1]})
    stacked = ChainTargets.stacked(np.array([3, 1]), old[:, [3, 1]])
    assert by_dict.bones == stacked.bones == (3, 1)
    assert all(isinstance(b, int) for b in stacked.bones)
    np.testing.assert_array_equal(by_dict.poses, stacked.poses)
    assert ChainTargets.of({}) == ((), None)
