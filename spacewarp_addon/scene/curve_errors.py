"""The error of what a bake wrote: the motion the control's F-curves play
against the motion its channels were solved for, in world space, at every
frame of the range. This is what reports state, not the solve's own miss."""

from __future__ import annotations

import numpy as np

from ..kernel.channels import compose_basis
from ..kernel.rotation import affine_inverse, rotation_angle
from .actions import evaluate


def played_channels(solution, fcurves: dict, frames):
    """The solution's channels (F, width) with every component that has an
    F-curve in ``fcurves`` ((channel, index) -> F-curve) as the curve plays it
    at ``frames``, modifiers included."""
    played = solution.channels.copy()
    columns = {"location": played.location, "scale": played.scale}
    columns[played.rotation_path] = played.rotation
    for (channel, index), fcurve in fcurves.items():
        if channel in columns:
            columns[channel][:, index] = evaluate(fcurve, frames)
    return played


def curve_errors(solution, fcurves: dict, frames) -> tuple[float, float]:
    """(largest distance in scene units, largest angle in degrees) between the
    world matrices the written curves give and those the solved channels give,
    at ``frames`` (the sample frames of ``solution``). Each frame's parent space
    (what turns a control's basis into its world matrix) is the solved one."""
    if not fcurves:
        return 0.0, 0.0
    solved = compose_basis(solution.channels)
    parent_space = solution.achieved @ affine_inverse(solved)  # (F, 4, 4)
    played = parent_space @ compose_basis(played_channels(solution, fcurves, frames))
    distance = np.linalg.norm(played[:, :3, 3] - solution.achieved[:, :3, 3], axis=1)
    return float(distance.max()), float(rotation_angle(played, solution.achieved).max())
