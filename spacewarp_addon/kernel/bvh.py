"""BVH motion in other axes: Blender's BVH exporter writes Blender's own axes
(Z up), while the clips it imports are usually Y up; re-expressing an export in
the source's axes lets it stand in for the source.

Under a change of axes ``C`` (new = C @ old, a rotation) a BVH skeleton maps
joint by joint, because BVH joints have no rest orientation: offsets and root
positions become ``C @ p``, every joint's rotation ``C @ R @ C^T``, each written
again as Euler angles in its own channel order, continuous from frame to frame.
"""

from __future__ import annotations

import numpy as np

from .rotation import euler_sequence, euler_to_matrix

#: Blender's BVH importer by default (forward -Z, up Y) maps BVH axes to Blender's
#: by this matrix: blender = Y_UP_TO_Z_UP @ bvh.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _joint_channels(lines: list[str]) -> list[list[str]]:
    """The channel names of each joint, in file order."""
    return [line.split()[2:] for line in lines if line.strip().startswith("CHANNELS")]


def change_bvh_axes(text: str, matrix: np.ndarray) -> str:
    """The BVH document ``text`` with its skeleton and motion expressed in axes
    ``matrix`` (3, 3) @ old axes. Frame count, frame time, channel orders and
    names stay as they are."""
    c = np.asarray(matrix, dtype=float)
    head, _, motion = text.partition("MOTION")
    lines = head.splitlines()
    out = []
    for line in lines:
        stripped = line.strip()
        if stripped.startswith("OFFSET"):
            indent = line[: len(line) - len(line.lstrip())]
            offset = c @ np.array(stripped.split()[1:4], dtype=float)
            line = f"{indent}OFFSET {offset[0]:.6f} {offset[1]:.6f} {offset[2]:.6f}"
        out.append(line)
    motion_lines = motion.strip("\n").splitlines()
    time_index = next(i for i, line in enumerate(motion_lines) if line.startswith("Frame Time"))
    header = motion_lines[: time_index + 1]
    values = np.array(
        [line.split() for line in motion_lines[time_index + 1 :] if line.strip()], dtype=float
    )
    column = 0
    by_order: dict[str, list[list[int]]] = {}
    for names in _joint_channels(lines):
        position = {n[0].upper(): column + i for i, n in enumerate(names) if n.endswith("position")}
        rotation = [n for n in names if n.endswith("rotation")]
        if len(position) == 3:
            cols = [position[a] for a in "XYZ"]
            values[:, cols] = values[:, cols] @ c.T
        if len(rotation) == 3:
            # BVH multiplies in channel order (the first listed outermost);
            # Blender's order string names the axis applied first.
            order = "".join(n[0].upper() for n in reversed(rotation))
            axes = {n[0].upper(): column + i for i, n in enumerate(names) if n.endswith("rotation")}
            by_order.setdefault(order, []).append([axes[a] for a in "XYZ"])
        column += len(names)
    for order, joints in by_order.items():
        cols = np.array(joints)  # (J, 3) columns of each joint's X, Y, Z angles
        angles = np.radians(values[:, cols])  # (F, J, 3)
        f, j = angles.shape[:2]
        matrices = euler_to_matrix(angles.reshape(-1, 3), order).reshape(f, j, 3, 3)
        rotated = c @ matrices @ c.T
        values[:, cols] = np.degrees(euler_sequence(rotated, order, angles[0]))
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in values)
    return "\n".join(out) + "\nMOTION\n" + "\n".join(header) + "\n" + body + "\n"
