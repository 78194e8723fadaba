"""The two things Spacewarp does to a scene, as plain functions the operators and
the batch command share: build a Spacewarp lattice around controls' motion, and
bake its warp. Bad input raises ``SpacewarpError`` before anything changes."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from ..kernel import Lattice
from . import preview
from .bake import BakeSettings, bake_warp, check_writable
from .capture import SampleSet, capture
from .controls import ControlError, ControlRef, ordered
from .lattice_object import SAMPLES_KEY, create_lattice_object, warp_options
from .sources import ensure_sources, forget_sources, restore_sources
from .warp import KEEP_AXIS, WarpSolution, lattices_at, solve, warp_targets


class SpacewarpError(ValueError):
    """Input that cannot be warped, with the reason for the user."""


@dataclass(frozen=True)
class LatticeOptions:
    resolution: tuple[int, int, int] = (4, 4, 4)
    padding: float = 0.1
    orientation: str = "WORLD"
    interpolation: str = "BEZIER"
    outside: str = "CLAMP"
    orthogonalize: str = "POLAR"


def build_lattice(
    context, refs: list[ControlRef], start: int, end: int, options=LatticeOptions(), progress=None
):
    """A Spacewarp lattice object enclosing the controls' motion over frames
    start..end, its settings and captured source motion stored on it."""
    if not refs:
        raise SpacewarpError("Nothing selected: select the pose bones or objects to warp")
    try:
        for ref in refs:
            ref.transform_owner()
    except ControlError as error:
        raise SpacewarpError(str(error)) from None
    refs = ordered(refs)
    if end <= start:
        raise SpacewarpError(
            f"The frame range must span at least two frames (got {start} to {end})"
        )
    from .footskate_data import RISKS_KEY, describe, extra_bones

    risks = describe(refs)
    samples = capture(
        context, refs, range(start, end + 1), progress=progress, extra_bones=extra_bones(risks)
    )
    world = samples.world_matrices()
    if np.ptp(world, axis=0).max() < 1e-9:
        raise SpacewarpError(
            f"The selected controls do not move in frames {start} to {end}: nothing to warp"
        )
    orientation = None
    if options.orientation == "ARMATURE":
        armature = next((r.object() for r in refs if r.object().type == "ARMATURE"), None)
        if armature is None:
            raise SpacewarpError("Armature orientation needs an armature among the controls")
        first = samples.armatures.get(armature.name)
        matrix = first.world[0] if first else np.array(armature.matrix_world)
        u, _, vt = np.linalg.svd(matrix[:3, :3])
        orientation = u @ vt
        if np.linalg.det(orientation) < 0:
            orientation[:, 2] *= -1
    lattice = Lattice.enclosing(
        world[..., :3, 3].reshape(-1, 3),
        orientation=orientation,
        padding=options.padding,
        resolution=tuple(options.resolution),
        interpolation=options.interpolation,
    )
    ob = create_lattice_object(context.collection or context.scene.collection, lattice)
    settings = ob.spacewarp
    settings.is_warp = True
    for ref in refs:
        item = settings.controls.add()
        item.target = ref.object()
        item.bone = ref.bone_name
    settings.frame_start, settings.frame_end = start, end
    settings.interpolation = options.interpolation
    settings.outside = options.outside
    settings.orthogonalize = options.orthogonalize
    settings.padding = options.padding
    settings.orientation = options.orientation
    settings.resolution = options.resolution
    ob[SAMPLES_KEY] = samples.to_idprop()
    ob[RISKS_KEY] = json.dumps(risks)
    return ob


def warp_of(context, ob) -> WarpSolution:
    """The warp of a Spacewarp lattice object's captured motion as the lattice is now."""
    settings = ob.spacewarp
    if SAMPLES_KEY not in ob:
        raise SpacewarpError(f"'{ob.name}' has no captured motion: build the lattice again")
    samples = SampleSet.from_idprop(ob[SAMPLES_KEY])
    try:
        for ref in samples.controls:
            ref.transform_owner()
        lattices = lattices_at(context, ob, samples.frames, **warp_options(settings))
    except (ValueError, ControlError) as error:
        raise SpacewarpError(str(error)) from None
    targets, folded, outside = warp_targets(
        lattices, samples.world_matrices(), KEEP_AXIS[settings.orthogonalize]
    )
    return WarpSolution(samples, solve(samples, targets), folded, outside, lattices[0].diagonal)


def prepare_bake(context, ob):
    """The warp of ``ob`` and the source copies made for it now (first bake)."""
    warp = warp_of(context, ob)
    problem = check_writable(warp.samples.controls)
    if problem:
        raise SpacewarpError(f"Nothing baked: {problem}")
    owners = list(dict.fromkeys(ref.object() for ref in warp.samples.controls))
    return warp, ensure_sources(ob.spacewarp, owners)


def cancel_bake(ob, created) -> None:
    """Every action back as it was before the bake; copies made by it dropped."""
    restore_sources(ob.spacewarp)
    forget_sources(ob.spacewarp, created)


def bake(context, ob, settings: BakeSettings, progress=None):
    """Bake the warp of Spacewarp lattice ``ob``; transactional (an error leaves
    every action as it was). Returns the report."""
    warp, created = prepare_bake(context, ob)
    try:
        with preview.paused(context):
            # Every bake starts again from the source, never from a warped result.
            restore_sources(ob.spacewarp)
            report = bake_warp(context, warp, settings, progress)
    except Exception:
        cancel_bake(ob, created)
        raise
    ob.spacewarp.report = report.as_text()
    return report
