"""Pure NumPy helpers shared by kernel tests (no bpy: kernel tests may import it)."""

import numpy as np


def bone_matrices(head: np.ndarray, tail: np.ndarray) -> np.ndarray:
    """World matrices (F, 4, 4) of a bone from ``head`` to ``tail`` (F, 3) (its Y axis)."""
    y = (tail - head) / np.linalg.norm(tail - head, axis=1, keepdims=True)
    x = np.cross(y, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    z = np.cross(x, y)
    m = np.tile(np.eye(4), (len(head), 1, 1))
    m[:, :3, 0], m[:, :3, 1], m[:, :3, 2], m[:, :3, 3] = x, y, z, head
    return m
