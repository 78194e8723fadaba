"""Blender's bone constraints that carry one bone with another, as NumPy over
frames: Copy Transforms, Copy Rotation and Copy Scale in their Replace mode,
Copy Location, Damped Track, and the influence blend Blender applies after each constraint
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


def _compose(location: np.ndarray, rotation: np.ndarray, size: np.ndarray) -> np.ndarray:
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


def copy_scale(
    owner: np.ndarray, target: np.ndarray, uniform: bool, power: float = 1.0
) -> np.ndarray:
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


def copy_location(owner: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Copy Location, every axis, no offset, none inverted (``loclike_evaluate``):
    the owner (F, 4, 4) moved to the target's (F, 4, 4) location."""
    out = owner.copy()
    out[:, :3, 3] = target[:, :3, 3]
    return out


#: Damped Track's axes (``track_dir_vecs``): X, Y, Z, -X, -Y, -Z.
TRACK_AXES = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1]], float)
_FLT_EPSILON = 1.1920929e-07


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations by ``angle`` (F,) about unit ``axis`` (F, 3) (Rodrigues,
    as ``axis_angle_normalized_to_mat3``)."""
    cos, sin = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    x, y, z = axis.T
    zero = np.zeros_like(x)
    cross = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(-1, 3, 3)
    return cos * np.eye(3) + sin * cross + (1 - cos) * axis[:, :, None] * axis[:, None, :]


def damped_track(owner: np.ndarray, target_point: np.ndarray, track: int = 1) -> np.ndarray:
    """Damped Track (``damptrack_do_transform``): the owner (F, 4, 4) turned
    about its head by the smallest rotation that points its axis ``TRACK_AXES
    [track]`` at ``target_point`` (F, 3); unchanged where the two coincide, or
    where the axis points straight away from it."""
    m = owner[:, :3, :3]
    to = target_point - owner[:, :3, 3]
    to_length = np.linalg.norm(to, axis=-1)
    tarvec = to / np.where(to_length != 0, to_length, 1.0)[:, None]
    obvec = m @ TRACK_AXES[track]
    ob_length = np.linalg.norm(obvec, axis=-1)
    obvec = np.where(
        (ob_length == 0)[:, None],
        TRACK_AXES[track],
        obvec / np.where(ob_length, ob_length, 1)[:, None],
    )
    raxis = np.cross(obvec, tarvec)
    angle = np.arccos(np.clip(np.einsum("fi,fi->f", obvec, tarvec), -1.0, 1.0))
    norm = np.linalg.norm(raxis, axis=-1)
    small = norm < 0.1
    angle = np.where(
        small & (norm >= _FLT_EPSILON),
        np.where(angle > np.pi / 2, np.pi - np.arcsin(np.minimum(norm, 1)), np.arcsin(norm)),
        angle,
    )
    # Opposite directions: half a turn about an axis made with the next track axis.
    other = np.cross(obvec, m @ TRACK_AXES[(track + 1) % 6])
    other_length = np.linalg.norm(other, axis=-1)
    opposite = (norm < _FLT_EPSILON) & (np.abs(angle) >= np.pi - 0.01) & (other_length != 0)
    raxis = np.where(
        opposite[:, None], other / np.where(other_length, other_length, 1)[:, None], raxis
    )
    raxis = (
        raxis
        / np.where(np.linalg.norm(raxis, axis=-1) > 0, np.linalg.norm(raxis, axis=-1), 1)[:, None]
    )
    angle = np.where(opposite, np.pi, angle)
    turned = (to_length != 0) & ((norm >= _FLT_EPSILON) | opposite)
    out = owner.copy()
    out[turned, :3, :3] = _axis_angle(raxis[turned], angle[turned]) @ m[turned]
    return out
