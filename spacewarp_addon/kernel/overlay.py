"""Geometry and colours of the viewport warnings, as plain arrays: the lattice
cells coloured by their stretch, and the controls' motion paths, source and
warped, with a dot per frame coloured by the stretch there (where feet will
skate). The draw code only uploads these arrays.

Shapes: positions (V, 3) world space, colours (V, 4) RGBA in 0..1, segment
indices (E, 2) into the positions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .lattice import Lattice
from .stretch import StretchReport, StretchThresholds

#: Severity levels of a cell or a point.
OK, WARNING, BEYOND, FOLDED = 0, 1, 2, 3

#: Default colours per severity: grey, amber, red, magenta.
DEFAULT_COLORS = np.array(
    [
        [0.7, 0.7, 0.7, 0.6],
        [1.0, 0.7, 0.1, 0.9],
        [1.0, 0.15, 0.1, 1.0],
        [1.0, 0.0, 1.0, 1.0],
    ]
)


@dataclass(frozen=True)
class OverlayGeometry:
    """Line segments and points to draw."""

    line_positions: np.ndarray  # (V, 3)
    line_colors: np.ndarray  # (V, 4)
    lines: np.ndarray  # (E, 2) indices
    point_positions: np.ndarray  # (P, 3)
    point_colors: np.ndarray  # (P, 4)


def severity(
    report: StretchReport, thresholds: StretchThresholds, warning_fraction: float = 0.75
) -> np.ndarray:
    """Severity per place (OK, WARNING, BEYOND, FOLDED), same shape as the report.

    WARNING starts ``warning_fraction`` of the way (in log scale) from 1 to a
    threshold: the cell is getting close to making feet skate.
    """
    log_stretch = np.log(np.maximum(report.max_stretch, 1e-12))
    log_shrink = np.log(np.maximum(report.min_stretch, 1e-12))
    near = (log_stretch > warning_fraction * np.log(thresholds.stretch)) | (
        log_shrink < warning_fraction * np.log(thresholds.shrink)
    )
    out = np.where(near, WARNING, OK)
    out = np.where(report.stretched | report.shrunk, BEYOND, out)
    return np.where(report.folded, FOLDED, out)


def _grid_edges(shape: Sequence[int]) -> np.ndarray:
    """(E, 2) flat indices (C order over (l, m, n)) of the edges between
    neighbouring lattice points, and (E,) the axis of each."""
    index = np.arange(int(np.prod(shape))).reshape(shape)
    edges, axes = [], []
    for axis in range(3):
        a = np.moveaxis(index, axis, 0)
        edges.append(np.stack([a[:-1].ravel(), a[1:].ravel()], axis=1))
        axes.append(np.full(edges[-1].shape[0], axis))
    return np.concatenate(edges), np.concatenate(axes)


def lattice_cells(
    lattice: Lattice, cell_severity: np.ndarray, colors: np.ndarray = DEFAULT_COLORS
) -> OverlayGeometry:
    """The deformed lattice's edges, each coloured by the worst cell it borders.

    ``cell_severity`` is (l-1, m-1, n-1); the cells' corner points are the dots.
    """
    shape = lattice.resolution
    points = lattice.points.reshape(-1, 3)
    edges, _ = _grid_edges(shape)
    # Worst severity of the cells around each point; an edge takes the lower of
    # its two ends, which is at least the worst cell that contains the edge.
    padded = np.full(tuple(s + 1 for s in shape), -1)
    padded[1:-1, 1:-1, 1:-1] = cell_severity
    around = np.full(shape, -1)
    for di in (0, 1):
        for dj in (0, 1):
            for dk in (0, 1):
                around = np.maximum(
                    around,
                    padded[di : di + shape[0], dj : dj + shape[1], dk : dk + shape[2]],
                )
    around = around.ravel()
    edge_severity = np.maximum(np.minimum(around[edges[:, 0]], around[edges[:, 1]]), 0)
    positions = points[edges].reshape(-1, 3)
    line_colors = np.repeat(colors[edge_severity], 2, axis=0)
    lines = np.arange(len(positions)).reshape(-1, 2)
    return OverlayGeometry(positions, line_colors, lines, points, colors[np.maximum(around, 0)])


def motion_paths(
    source: np.ndarray,
    warped: np.ndarray,
    point_severity: np.ndarray,
    colors: np.ndarray = DEFAULT_COLORS,
    source_color: tuple[float, float, float, float] = (0.5, 0.5, 0.9, 0.5),
) -> OverlayGeometry:
    """Paths of C controls over F frames: the source path (``source`` (F, C, 3)) as
    thin lines of ``source_color``, the warped one (``warped`` (F, C, 3)) with a
    dot per frame and control coloured by ``point_severity`` (F, C)."""
    f, c = source.shape[:2]
    per_path = np.arange(f - 1)
    lines = []
    positions = []
    line_colors = []
    for k, path in enumerate((source, warped)):
        base = k * f * c
        flat = path.transpose(1, 0, 2).reshape(-1, 3)  # control-major
        positions.append(flat)
        starts = (base + np.arange(c)[:, None] * f + per_path).ravel()
        lines.append(np.stack([starts, starts + 1], axis=1))
        if k == 0:
            line_colors.append(np.tile(np.asarray(source_color, float), (f * c, 1)))
        else:
            line_colors.append(colors[point_severity.T.reshape(-1)])
    positions = np.concatenate(positions)
    return OverlayGeometry(
        positions,
        np.concatenate(line_colors),
        np.concatenate(lines) if lines else np.zeros((0, 2), int),
        warped.reshape(-1, 3),
        colors[point_severity.reshape(-1)],
    )
