"""The error of what a bake wrote: the motion the control's F-curves play
against the motion its channels were solved for, in world space, at every
frame of the range. This is what reports state, not the solve's own miss."""

from __future__ import annotations

import numpy as np

from ...kernel.channels import compose_basis
from ...kernel.rotation import affine_inverse, rotation_angle
from ..blender.actions import evaluate
from ..solve.warp import ControlSolution


def played_channels(
    solution: ControlSolution,
    fits: dict,
    fcurves: dict,
    frames: np.ndarray,
    use_fitted: bool = True,
):
    """The solution's channels (F, width) with every component a bake wrote as
    its curve plays it at ``frames``, modifiers included: ``fits`` are the
    ChannelFits written (their ``played`` values at the sample frames where the
    fit measured them, unless ``use_fitted`` is False), ``fcurves`` ((channel,
    index) -> F-curve) the curves to evaluate otherwise."""
    played = solution.channels.copy()
    columns = {"location": played.location, "scale": played.scale}
    columns[played.rotation_path] = played.rotation
    for fit in fits:
        if fit.path not in columns:
            continue
        if fit.played is not None and use_fitted:
            columns[fit.path][:, fit.index] = fit.played
        elif (fit.path, fit.index) in fcurves:
            columns[fit.path][:, fit.index] = evaluate(fcurves[(fit.path, fit.index)], frames)
    return played


def curve_errors(
    solution: ControlSolution,
    fits: dict,
    fcurves: dict,
    frames: np.ndarray,
    use_fitted: bool = True,
) -> tuple[float, float]:
    """(largest distance in scene units, largest angle in degrees) between the
    world matrices the written curves give and those the solved channels give,
    at ``frames`` (the sample frames of ``solution``; ``use_fitted`` False
    evaluates every written curve there). Each frame's parent space (what turns
    a control's basis into its world matrix) is the solved one."""
    if not fits:
        return 0.0, 0.0
    solved = compose_basis(solution.channels)
    parent_space = solution.achieved @ affine_inverse(solved)  # (F, 4, 4)
    channels = played_channels(solution, fits, fcurves, frames, use_fitted)
    played = parent_space @ compose_basis(channels)
    distance = np.linalg.norm(played[:, :3, 3] - solution.achieved[:, :3, 3], axis=1)
    return float(distance.max()), float(rotation_angle(played, solution.achieved).max())


def many_curve_errors(controls: list[tuple], frames: np.ndarray) -> list[tuple[float, float]]:
    """``curve_errors`` of many controls, ``controls`` (solution, fits, fcurves)
    all at ``frames`` (their sample frames): the same numbers, those of one
    rotation mode worked out together (every step is frame by frame, so
    stacking the controls changes no bit), far fewer NumPy calls."""
    out: list[tuple[float, float] | None] = [None] * len(controls)
    groups: dict[tuple, list[int]] = {}
    for i, (solution, fits, _) in enumerate(controls):
        if not fits:
            out[i] = (0.0, 0.0)
        else:
            key = (solution.channels.rotation_mode, solution.achieved.shape)
            groups.setdefault(key, []).append(i)
    for (_, shape), members in groups.items():
        if len(members) == 1 or shape[0] * 16 <= 64:
            # Alone, or a few frames (``affine_inverse`` takes LAPACK there).
            for i in members:
                out[i] = curve_errors(*controls[i], frames)
            continue
        solutions = [controls[i][0] for i in members]
        played = [played_channels(*controls[i], frames) for i in members]
        solved = compose_basis(_stacked([s.channels for s in solutions]))
        achieved = np.stack([s.achieved for s in solutions])
        parent_space = achieved @ affine_inverse(solved)  # (n, F, 4, 4)
        played = parent_space @ compose_basis(_stacked(played))
        distance = np.linalg.norm(played[..., :3, 3] - achieved[..., :3, 3], axis=-1)
        angle = rotation_angle(played, achieved)
        for k, i in enumerate(members):
            out[i] = (float(distance[k].max()), float(angle[k].max()))
    return out


def _stacked(channels: list) -> object:
    """Channels (F, width) of controls of one rotation mode as (n, F, width)."""
    first = channels[0]
    return type(first)(
        np.stack([c.location for c in channels]),
        np.stack([c.rotation for c in channels]),
        np.stack([c.scale for c in channels]),
        first.rotation_mode,
    )
