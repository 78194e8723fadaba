"""Blender's bone constraints that carry one bone with another, as NumPy over
frames: Copy Transforms, Copy Rotation and Copy Scale in their Replace mode,
and the influence blend Blender applies after each constraint
(``interp_m4_m4m4``: the polar parts blended, rotations by slerp).

Everything acts on (F, 4, 4) matrices in one space (world, or bone-local for
constraints in local space): ``owner`` the matrix before the constraint,
``target`` the target's.
"""

from __future__ import annotations

import numpy as np

from .channels import split_basis
from .rotation import matrix_to_quaternion, quaternion_to_matrix


def _polar(m: np.ndarray):
    """(U, P) with ``m = U @ P``, U orthogonal and P symmetric, for (F, 3, 3)
    matrices (Blender's ``mat3_polar_decompose``); U never mirrors: a mirrored
    one is negated together with P, as Blender does before making it a quaternion."""
    u, s, vt = np.linalg.svd(m)
    rotation = u @ vt
    stretch = np.swapaxes(vt, -1, -2) @ (s[..., :, None] * vt)
    mirrored = np.linalg.det(rotation) < 0
    rotation[mirrored] *= -1.0
    stretch[mirrored] *= -1.0
    return rotation, stretch


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Blender's ``interp_qt_qtqt`` of (F, 4) quaternions: the shorter way round."""
    cos = np.einsum("fi,fi->f", a, b)
    a = np.where(cos[:, None] < 0, -a, a)
    cos = np.abs(cos)
    omega = np.arccos(np.clip(cos, -1.0, 1.0))
    far = (1.0 - cos) > 1e-4
    sin = np.where(far, np.sin(omega), 1.0)
    first = np.where(far, np.sin((1.0 - t) * omega) / sin, 1.0 - t)
    second = np.where(far, np.sin(t * omega) / sin, t)
    return first[:, None] * a + second[:, None] * b


def blend(before: np.ndarray, after: np.ndarray, influence: float) -> np.ndarray:
    """The result of a constraint at ``influence``: (F, 4, 4) matrices before
    and after it blended as Blender's ``interp_m4_m4m4``."""
    if influence >= 1.0:
        return after.copy()
    u_before, p_before = _polar(before[:, :3, :3])
    u_after, p_after = _polar(after[:, :3, :3])
    turn = quaternion_to_matrix(
        _slerp(matrix_to_quaternion(u_before), matrix_to_quaternion(u_after), influence)
    )
    out = np.zeros_like(before)
    out[:, :3, :3] = turn @ (p_before + influence * (p_after - p_before))
    out[:, :3, 3] = before[:, :3, 3] + influence * (after[:, :3, 3] - before[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def _loc_rot_size(m: np.ndarray):
    """Location (F, 3), rotation (F, 3, 3) and size (F, 3) of (F, 4, 4) matrices,
    as Blender's ``mat4_to_loc_rot_size`` (``split_basis``, one matrix per frame)."""
    location, rotation, size = split_basis(m[:, None])
    return location[:, 0], rotation[:, 0], size[:, 0]


def _compose(location, rotation, size) -> np.ndarray:
    out = np.zeros((len(location), 4, 4))
    out[:, :3, :3] = rotation * size[:, None, :]
    out[:, :3, 3] = location
    out[:, 3, 3] = 1.0
    return out


def copy_rotation(owner: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Copy Rotation, every axis, Replace: the owner's location and size with
    the target's rotation (its axes normalized; a sheared target's nearest
    rotation, where Blender orthogonalizes it from its Y axis)."""
    location, _, size = _loc_rot_size(owner)
    _, rotation, _ = _loc_rot_size(target)
    return _compose(location, rotation, size)


def copy_scale(owner: np.ndarray, target: np.ndarray, uniform: bool, power: float = 1.0):
    """Copy Scale, every axis, no offset: the owner's axes scaled to the
    target's lengths (``uniform``: all to the cube root of its volume), raised
    to ``power``."""
    owner_size = np.linalg.norm(owner[:, :3, :3], axis=1)
    if uniform:
        volume = np.abs(np.linalg.det(target[:, :3, :3]))
        size = np.repeat(np.cbrt(volume)[:, None], 3, axis=1)
    else:
        size = np.linalg.norm(target[:, :3, :3], axis=1)
    size = size**power
    factor = np.where(owner_size != 0, size / np.where(owner_size != 0, owner_size, 1.0), 1.0)
    out = owner.copy()
    out[:, :3, :3] *= factor[:, None, :]
    return out
