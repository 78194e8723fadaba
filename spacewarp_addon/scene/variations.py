"""Crowd variations: many warped clips from one, each through its own random
smooth lattice (kernel/variations.py), baked into its own copy of each warped
object's action (``<action>.var01`` ...). The source actions stay active and
untouched; a failure leaves no variation behind."""

from __future__ import annotations

from dataclasses import dataclass

import bpy

import numpy as np

from ..kernel import Lattice, StretchThresholds
from ..kernel.errors import InputError
from ..kernel.variations import draw_variation
from .bake.curves import BakeReport, BakeSettings
from .bake.sources import ensure_sources, forget_sources, restore_poses, sources_in_place
from .blender.controls import ControlRef
from .capture.samples import has_samples, stored_samples
from .lattice.lattice_object import kernel_lattice, warp_options, write_points
from .session import bake


@dataclass
class Variation:
    """One variation: its number (1-based), seed, the actions baked for it
    (object name -> action name), its largest cell stretch, draws needed, its
    report and its kernel lattice."""

    number: int
    seed: int
    actions: dict[str, str]
    max_stretch: float
    draws: int
    report: BakeReport
    lattice: object


def variation_seed(seed: int, number: int) -> int:
    """The seed of variation ``number`` of a run seeded ``seed``: ``--variations 1
    --seed`` with it makes that variation again."""
    return seed + number - 1


def _owners(lattice_object: bpy.types.Object):
    refs = [
        ControlRef(c.target.name, c.bone) for c in lattice_object.spacewarp.controls if c.target
    ]
    owners = list(dict.fromkeys(ref.object() for ref in refs))
    for ob in owners:
        adt = ob.animation_data
        if adt is None or adt.action is None:
            raise InputError(f"'{ob.name}' has no action to make variations of")
    return owners


def make_variations(
    context: bpy.types.Context,
    lattice_object: bpy.types.Object,
    count: int,
    seed: int,
    amount: float,
    settings: BakeSettings | None = None,
    thresholds: StretchThresholds | None = None,
    ground_plane: bool = False,
) -> list[Variation]:
    """Bake ``count`` variations of a Spacewarp lattice's controls, variation n
    through a random smooth lattice drawn from ``variation_seed(seed, n)`` with
    offsets up to ``amount`` box fractions, every cell within ``thresholds``.
    The lattice is left at rest and the source actions active."""
    settings = settings or BakeSettings()
    thresholds = thresholds or StretchThresholds()
    if not 1 <= count <= 1000:
        raise InputError(f"variations: expected 1 to 1000, got {count}")
    owners = _owners(lattice_object)
    rest = kernel_lattice(lattice_object, **warp_options(lattice_object.spacewarp))
    rest = rest.with_points(rest.rest_points)
    sources = {ob: (ob.animation_data.action, ob.animation_data.action_slot) for ob in owners}
    points = _points_of(lattice_object)  # a failure puts them back bit for bit
    # The source actions themselves are what every variation's bake starts from.
    controls = stored_samples(lattice_object).controls if has_samples(lattice_object) else None
    created = ensure_sources(lattice_object.spacewarp, owners, controls)
    # Each variation's bake starts from a copy of the same actions: if they hold
    # their sources' keys now, no bake needs to restore them (checked once).
    in_place = sources_in_place(lattice_object.spacewarp)
    prepared = {}  # what the bakes share, made by the first: they warp one capture
    made, results, finished = [], [], False
    try:
        for number in range(1, count + 1):
            own_seed = variation_seed(seed, number)
            lattice, stretch, draws = _drawn(
                rest, number, own_seed, amount, thresholds, ground_plane
            )
            write_points(lattice_object, lattice)
            actions = _play_copies(sources, number, made)
            report = bake(
                context, lattice_object, settings, sources_in_place=in_place, prepared=prepared
            )
            results.append(Variation(number, own_seed, actions, stretch, draws, report, lattice))
            _play(sources)
            restore_poses(lattice_object.spacewarp)
        finished = True
    except BaseException:
        _play(sources)
        restore_poses(lattice_object.spacewarp)
        for action in made:
            bpy.data.actions.remove(action)
        forget_sources(lattice_object.spacewarp, created)
        raise
    finally:
        if finished:
            write_points(lattice_object, rest)
        else:
            _put_points(lattice_object, points)
    return results


def _drawn(
    rest: Lattice,
    number: int,
    seed: int,
    amount: float,
    thresholds: StretchThresholds,
    ground: bool,
) -> tuple:
    """``draw_variation`` of variation ``number`` from ``seed``; a failure names
    the variation."""
    try:
        return draw_variation(rest, np.random.default_rng(seed), amount, thresholds, ground)
    except InputError as error:
        raise InputError(f"variation {number}: {error}") from None


def _points_of(lattice_object: bpy.types.Object) -> np.ndarray:
    """(P * 3,) float32 ``co_deform`` of the lattice's points, as stored."""
    points = lattice_object.data.points
    flat = np.empty(len(points) * 3, dtype=np.float32)
    points.foreach_get("co_deform", flat)
    return flat


def _put_points(lattice_object: bpy.types.Object, flat: np.ndarray) -> None:
    """The lattice's points back at ``_points_of``'s values, exactly."""
    lattice_object.data.points.foreach_set("co_deform", flat)
    lattice_object.data.update_tag()


def _play_copies(sources: dict[bpy.types.Object, tuple], number: int, made: list) -> dict[str, str]:
    """Each object plays a copy of its source action named ``<action>.varNN``
    (appended to ``made``); returns object name -> its copy's name."""
    actions = {}
    for ob, (action, slot) in sources.items():
        copy = action.copy()
        copy.name = f"{action.name}.var{number:02d}"
        copy.use_fake_user = True  # kept in the file, though no object plays it
        made.append(copy)
        ob.animation_data.action = copy
        ob.animation_data.action_slot = copy.slots.get(slot.identifier) if slot else None
        actions[ob.name] = copy.name
    return actions


def _play(sources: dict[bpy.types.Object, tuple]) -> None:
    """Every object plays its source action again."""
    for ob, (action, slot) in sources.items():
        ob.animation_data.action = action
        ob.animation_data.action_slot = slot
