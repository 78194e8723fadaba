"""Random smooth warps for crowd variations: lattice offsets drawn at random,
smoothed so neighbouring points move together, and drawn again until no cell
stretches, shrinks or folds beyond the warning thresholds (feet do not skate).

Offsets are in box fractions, like presets, so one amount suits clips of any
size; a variation is reproducible from its own seed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import InputError
from .lattice import Lattice
from .stretch import StretchThresholds, cell_stretch

#: Largest amplitude asked for, in box fractions (beyond it no draw keeps cells
#: within any sensible threshold).
MAX_AMOUNT = 0.5
#: Draws tried per variation before the amplitude is given up on.
MAX_DRAWS = 64
#: Smoothing passes of the [1, 2, 1] / 4 filter along each axis.
SMOOTHING = 2


def smooth_offsets(
    resolution: Sequence[int], rng: np.random.Generator, amount: float, ground_plane: bool = False
) -> np.ndarray:
    """Random offsets (l, m, n, 3) in box fractions, largest component ``amount``,
    smoothed over neighbouring points; with ``ground_plane`` only along the
    box's first two axes (the lattice's X and Y)."""
    offsets = rng.standard_normal((*resolution, 3))
    for _ in range(SMOOTHING):
        for axis in range(3):
            if offsets.shape[axis] < 3:
                continue
            padded = np.concatenate(
                [
                    np.take(offsets, [0], axis=axis),
                    offsets,
                    np.take(offsets, [-1], axis=axis),
                ],
                axis=axis,
            )
            n = offsets.shape[axis]
            offsets = (
                np.take(padded, range(0, n), axis=axis)
                + 2.0 * np.take(padded, range(1, n + 1), axis=axis)
                + np.take(padded, range(2, n + 2), axis=axis)
            ) / 4.0
    offsets -= offsets.reshape(-1, 3).mean(axis=0)  # a variation, not a move of the whole
    if ground_plane:
        offsets[..., 2] = 0.0
    largest = np.abs(offsets).max()
    return offsets * (amount / largest) if largest > 0 else offsets


def draw_variation(
    rest: Lattice,
    rng: np.random.Generator,
    amount: float,
    thresholds: StretchThresholds | None = None,
    ground_plane: bool = False,
) -> tuple[Lattice, float, int]:
    """(lattice, largest principal stretch, draws) of a random smooth warp of the
    rest lattice ``rest`` whose cells all stay within ``thresholds`` and unfolded.
    InputError if ``MAX_DRAWS`` draws all break them (ask for a smaller amount)."""
    thresholds = thresholds or StretchThresholds()
    if not 0.0 < amount <= MAX_AMOUNT:
        raise InputError(f"amount: expected more than 0 and at most {MAX_AMOUNT}, got {amount}")
    axes = rest.matrix_world[:3, :3] / np.linalg.norm(rest.matrix_world[:3, :3], axis=0)
    extent = rest.box_size  # world lengths of the box along its axes
    for draw in range(1, MAX_DRAWS + 1):
        offsets = smooth_offsets(rest.resolution, rng, amount, ground_plane)
        warped = rest.with_displacements((offsets * extent) @ axes.T)
        cells = cell_stretch(warped, thresholds)
        if not cells.warns.any():
            return warped, float(cells.max_stretch.max()), draw
    raise InputError(
        f"no draw of amount {amount:g} kept every cell within {thresholds.shrink:g}x to "
        f"{thresholds.stretch:g}x in {MAX_DRAWS} tries: ask for a smaller amount"
    )
