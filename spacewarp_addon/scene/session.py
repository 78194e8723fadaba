"""The two things Spacewarp does to a scene, as plain functions the operators and
the batch command share: build a Spacewarp lattice around controls' motion, and
bake its warp. Bad input raises ``InputError`` before anything changes."""

from __future__ import annotations

import fnmatch
import json
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field

import bpy

import numpy as np

from ..kernel import Lattice, polar_rotation
from ..kernel.errors import InputError
from ..kernel.messages import shown
from ..kernel.preset import check_point_count, check_resolution
from ..kernel.stretch import cell_folds
from .bake import layer
from .bake.curves import (
    BakeReport,
    BakeSettings,
    bake_steps,
    check_writable,
    controls_at_risk,
    run_steps,
)
from .bake.simplify import remember_written
from .bake.sources import ActionSnapshot, ensure_sources, forget_sources, restore_sources
from .blender.actions import NonFiniteKeys
from .blender.controls import ControlRef, ordered, split_object_name
from .capture.samples import (
    SAMPLES_KEY,
    SMALLEST_SCALE,
    SampleSet,
    capture_with_paths,
    stored_samples,
    unwarpable_controls,
)
from .feet.plants import (
    PLANTS_KEY,
    PlantSetup,
    detect_contacts,
    parse_feet,
    plant_setup,
    plant_setup_of,
    planted_targets,
    remember_plants,
    scene_fps,
    store_contacts,
    stored_contacts,
    with_leg_controls,
)
from .feet.skate_bones import RISKS_KEY, extra_bones, risk_bones_by_armature
from .lattice.lattice_object import (
    BLENDER_TO_KERNEL,
    create_lattice_object,
    lattices_at,
    warp_options,
)
from .preview import live as preview
from .solve.between_frames import keyed_on_every_frame, warp_between
from .solve.warp import KEEP_AXIS, Solver, WarpSolution, solve, warp_targets

#: The key under which a Spacewarp lattice keeps how its source was captured (JSON).
CAPTURED_KEY = "_spacewarp_captured"
#: Set on a Spacewarp lattice by a revert, dropped by the next bake that writes:
#: a second revert has nothing to give back.
REVERTED_KEY = "_spacewarp_reverted"


@dataclass(frozen=True)
class LatticeOptions:
    resolution: tuple[int, int, int] = (4, 4, 4)
    padding: float = 0.1
    orientation: str = "WORLD"
    interpolation: str = "BEZIER"
    outside: str = "CLAMP"
    orthogonalize: str = "POLAR"
    plants: bool = True
    feet: str = ""  # foot bones, "ARMATURE:BONE_GLOB" or "BONE_GLOB" entries by ";"


def check_not_collapsed(samples: SampleSet) -> None:
    """InputError naming the first control whose world matrix is singular
    (a parent or itself scaled to 0 on an axis: its warp would be NaN) or
    drawn below ``SMALLEST_SCALE`` (an armature at object scale 1e-10)."""
    collapsed, tiny = unwarpable_controls(samples)
    if collapsed:
        label, frames = collapsed[0]
        more = f" (and {len(collapsed) - 1} more controls)" if len(collapsed) > 1 else ""
        raise InputError(
            f"'{label}'{more} is flat at frame {frames[0]} ({len(frames)} frames in all): it or "
            "a parent is scaled to 0 along an axis, so no warp of it is defined; give "
            "every scale a non-zero value"
        )
    if tiny:
        label, frames = tiny[0]
        raise InputError(
            f"'{label}' is drawn at a scale below {SMALLEST_SCALE:g} at frame {frames[0]} (an "
            "object scaled to almost 0): too small to warp at float precision; scale it (or "
            "its armature) up first"
        )


def check_feet(text: str, refs: list[ControlRef], option: str = "Feet") -> None:
    """InputError unless every entry of a Feet field (``ARMATURE:BONE_GLOB``, or
    ``BONE_GLOB`` for every armature among ``refs``; entries by ``;``) matches
    some bone: a glob that matches nothing is a typo, never "find the feet"."""
    armatures = [ob for ob in dict.fromkeys(r.object() for r in refs) if ob.type == "ARMATURE"]
    for entry in (e.strip() for e in text.split(";")):
        if not entry:
            continue
        name, glob = split_object_name(entry)
        named = bpy.data.objects.get(name)
        among = [named] if named is not None and named.type == "ARMATURE" and glob else None
        if among is None:
            among, glob = armatures, entry
        if not any(fnmatch.fnmatchcase(b.name, glob) for ob in among for b in ob.data.bones):
            where = ", ".join(shown(ob.name) for ob in among) or "no armature among the controls"
            raise InputError(f"{option} {shown(entry)}: no bone of {where} matches {shown(glob)}")


def _checked_controls(refs: list[ControlRef], start: int, end: int) -> list[ControlRef]:
    """The controls, parents first; InputError for any that cannot be warped."""
    if not refs:
        raise InputError("Nothing selected: select the pose bones or objects to warp")
    for ref in refs:
        ref.transform_owner()
    if end <= start:
        raise InputError(f"The frame range must span at least two frames (got {start} to {end})")
    return ordered(refs)


def _orientation(refs: Sequence[ControlRef], samples: SampleSet, options: LatticeOptions):
    """(3, 3) rotation of the lattice box, or None for the world axes."""
    if options.orientation != "ARMATURE":
        return None
    armature = next((r.object() for r in refs if r.object().type == "ARMATURE"), None)
    if armature is None:
        raise InputError("Armature orientation needs an armature among the controls")
    first = samples.armatures.get(armature.name)
    matrix = first.world[0] if first else np.array(armature.matrix_world)
    rotations, _ = polar_rotation(matrix[None, :3, :3])  # never a reflection
    return rotations[0]


def _store(
    ob: bpy.types.Object,
    refs: Sequence[ControlRef],
    start: int,
    end: int,
    options: LatticeOptions,
    captured: object,
) -> None:
    """A Spacewarp lattice's settings and captured motion, saved with the file."""
    samples, risks, setup = captured.samples, captured.risks, captured.setup
    settings = ob.spacewarp
    settings.is_warp = True
    settings.controls.clear()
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
    settings.plants = options.plants
    settings.feet = options.feet
    ob[SAMPLES_KEY] = samples.to_idprop()
    ob[RISKS_KEY] = json.dumps(risks)
    ob[PLANTS_KEY] = setup.to_json()
    ob[CAPTURED_KEY] = json.dumps(captured.paths)
    store_contacts(settings, captured.contacts)


@dataclass
class _Capture:
    """The checked controls (parents first), what was captured for them, and
    their feet."""

    refs: list[ControlRef]
    samples: SampleSet
    risks: dict
    setup: PlantSetup
    contacts: list
    paths: dict = field(default_factory=dict)  # label -> how it was captured

    def user_world(self) -> np.ndarray:
        """(F, C', 4, 4) world matrices of the controls given (not the legs)."""
        world = self.samples.world_matrices()
        chosen = set(self.refs)
        return world[:, [c for c, r in enumerate(self.samples.controls) if r in chosen]]


def _captured(
    context: bpy.types.Context,
    refs: Sequence[ControlRef],
    start: int,
    end: int,
    options: LatticeOptions,
    progress: Callable[[int, int], None] | None = None,
):
    """The controls' samples, foot-skate risk bones and feet over start..end."""
    refs = _checked_controls(refs, start, end)
    check_feet(options.feet, refs)
    risks = risk_bones_by_armature(refs)
    setup = plant_setup(refs, parse_feet(options.feet))
    with layer.sources_only():  # a layer's warp is of the source, not of other layers
        samples, paths = capture_with_paths(
            context,
            with_leg_controls(refs, setup),
            range(start, end + 1),
            progress=progress,
            extra_bones=extra_bones(risks),
        )
    check_not_collapsed(samples)
    captured = _Capture(refs, samples, risks, setup, [], paths)
    world = captured.user_world()
    if np.ptp(world, axis=0).max() < 1e-9 * _small_scale(world):
        raise InputError(
            f"The selected controls do not move in frames {start} to {end}: nothing to warp"
        )
    captured.contacts = detect_contacts(samples, setup, scene_fps(context.scene))
    return captured


def _small_scale(world: np.ndarray) -> float:
    """The scale the controls are drawn at, (F, C, 4, 4) world matrices (the
    median of their longest axes), where below 1; else 1. What the absolute
    sizes below a unit (the smallest lattice) scale by, so that a character at
    object scale 1e-8 is warped as at scale 1."""
    axes = np.linalg.norm(world[..., :3, :3], axis=-2).max(axis=-1)
    return min(1.0, float(np.median(axes)))


def build_lattice(
    context: bpy.types.Context,
    refs: list[ControlRef],
    start: int,
    end: int,
    options: LatticeOptions = LatticeOptions(),
    progress: Callable[[int, int], None] | None = None,
) -> bpy.types.Object:
    """A Spacewarp lattice object enclosing the controls' motion over frames
    start..end, its settings and captured source motion stored on it."""
    check_resolution(tuple(options.resolution))
    check_point_count(tuple(options.resolution), "Resolution")
    captured = _captured(context, refs, start, end, options, progress)
    world = captured.user_world()
    lattice = Lattice.enclosing(
        world[..., :3, 3].reshape(-1, 3),
        min_size=1e-3 * _small_scale(world),
        orientation=_orientation(captured.refs, captured.samples, options),
        padding=options.padding,
        resolution=tuple(options.resolution),
        interpolation=options.interpolation,
    )
    ob = create_lattice_object(context.collection or context.scene.collection, lattice)
    _store(ob, captured.refs, start, end, options, captured)
    return ob


def adopt_lattice(
    context: bpy.types.Context,
    ob: bpy.types.Object,
    refs: Sequence[ControlRef],
    start: int,
    end: int,
    interpolation: str | None = None,
    plants: LatticeOptions | None = None,
) -> bpy.types.Object:
    """Make a plain lattice object (its shape and box as they are) the Spacewarp
    lattice of the controls over start..end. ``interpolation`` None keeps the
    lattice's own Blender type (of its U axis); ``plants`` (a LatticeOptions)
    gives its plants and feet settings."""
    if ob.type != "LATTICE":
        raise InputError(f"'{ob.name}' is not a lattice object")
    data = ob.data
    own = BLENDER_TO_KERNEL[data.interpolation_type_u]
    given = plants or LatticeOptions()
    options = LatticeOptions(
        resolution=(data.points_u, data.points_v, data.points_w),
        interpolation=interpolation or own,
        plants=given.plants,
        feet=given.feet,
    )
    captured = _captured(context, refs, start, end, options)
    _store(ob, captured.refs, start, end, options, captured)
    return ob


def check_has_volume(ob: bpy.types.Object, lattices: list[Lattice]) -> None:
    """InputError when the deformed points of lattice object ``ob`` leave no
    volume: every cell folded or flat (``cell_folds``) in every one of
    ``lattices`` (one per frame the bake uses, or one for all). Its warp would
    squash the motion into a plane or turn it inside out; a lattice folding some
    cells on some frames is only a warning."""
    if any(not cell_folds(lattice).all() for lattice in lattices):
        return
    frames = " at every frame" if len(lattices) > 1 else ""
    raise InputError(
        f"Nothing baked: every cell of '{ob.name}' is folded or flat{frames} (its points leave "
        "no volume): move its points apart in Edit Mode so every cell keeps depth along each "
        "axis, or load a preset"
    )


def warp_of(
    context: bpy.types.Context, ob: bpy.types.Object, prepared: dict | None = None
) -> WarpSolution:
    """The warp of a Spacewarp lattice object's captured motion as the lattice is
    now. ``prepared``: kept between many warps of the same capture (variations),
    it holds the ``Solver`` of the stored samples made by the first of them."""
    settings = ob.spacewarp
    solver = None if prepared is None else prepared.get("solver")
    samples = stored_samples(ob) if solver is None else solver.samples
    check_not_collapsed(samples)
    for ref in samples.controls:
        ref.transform_owner()
    lattices = lattices_at(context, ob, samples.frames, **warp_options(settings))
    check_has_volume(ob, lattices)
    world = samples.world_matrices()
    targets, folded, outside = warp_targets(lattices, world, KEEP_AXIS[settings.orthogonalize])
    setup = plant_setup_of(ob)
    keep_axis = KEEP_AXIS[settings.orthogonalize]
    targets, plants = planted_targets(
        samples,
        targets,
        setup,
        stored_contacts(settings),
        settings.plants,
        lattices,
        keep_axis,
        pinned={pin.control for pin in settings.pins},
        world=world,
    )
    # The legs captured for the plants are not the user's: where they leave the
    # lattice is no warning.
    added = [c for c, ref in enumerate(samples.controls) if ref.label in set(setup.added)]
    outside[:, added] = 0.0
    moves = max(float(np.abs(lattice.displacements).max()) for lattice in lattices)
    if prepared is None:
        solved = solve(samples, targets)
    else:
        # What ``solve`` does, its preparation (rests, locks, the baseline) kept.
        solver = prepared.setdefault("solver", solver or Solver(samples))
        solved = solver.solve(targets)
    return WarpSolution(
        samples,
        solved,
        folded,
        outside,
        lattices[0].diagonal,
        plants,
        moves / lattices[0].diagonal,
    )


def start_bake(
    context: bpy.types.Context,
    ob: bpy.types.Object,
    settings: BakeSettings,
    sources_in_place: bool = False,
    prepared: object = None,
) -> Generator[tuple[int, int], None, BakeReport]:
    """Check and prepare a bake of Spacewarp lattice ``ob``; InputError
    (nothing changed) when it cannot run. Returns the bake as a generator that
    yields (done, total) after each step and returns the ``BakeReport``.
    ``sources_in_place``: the actions already hold their sources' keys
    (``sources.sources_in_place``), so the bake need not restore them first.

    Transactional: if a step fails, or the generator is closed before the end
    (Esc), every action is put back as it was before the bake (an earlier bake
    stays) and the source copies made for it are dropped. The live preview is
    off while it runs. ``prepared``: see ``warp_of``.
    """
    warp = warp_of(context, ob, prepared)
    problem = check_writable(warp.samples.controls)
    owners = list(dict.fromkeys(ref.object() for ref in warp.samples.controls))
    problem = problem or layer.problem(ob, owners, settings.target)
    if problem:
        raise InputError(f"Nothing baked: {problem}")
    if settings.target == "LAYER":
        return _bake_layer(context, ob, warp, settings)
    return _bake(context, ob, warp, settings, sources_in_place)


def _bake_layer(
    context: bpy.types.Context, ob: bpy.types.Object, warp: WarpSolution, settings: BakeSettings
):
    """``_bake`` onto NLA layer tracks (``layer.bake_layer``), the source untouched
    (an earlier bake of this lattice into the actions is undone first)."""
    owners = list(dict.fromkeys(ref.object() for ref in warp.samples.controls))
    with preview.paused(context):
        controls = warp.samples.controls
        snapshot = ActionSnapshot(owners if len(ob.spacewarp.sources) else [], controls)
        finished = False
        try:
            with layer.sources_active(owners):
                restore_sources(ob.spacewarp, remove_created=False)
            between = lambda: _between(context, ob, warp, settings)  # noqa: E731
            report = yield from layer.bake_layer(context, ob, warp, settings, between)
            finished = True
        finally:
            if not finished:
                snapshot.restore()
            snapshot.discard()
    ob.spacewarp.report = report.as_text()
    _forget_revert(ob)
    return report


def _forget_revert(ob: bpy.types.Object) -> None:
    """A bake wrote: the next revert has something to give back."""
    if REVERTED_KEY in ob:
        del ob[REVERTED_KEY]


def _bake(
    context: bpy.types.Context,
    ob: bpy.types.Object,
    warp: WarpSolution,
    settings: BakeSettings,
    sources_in_place: bool = False,
):
    owners = list(dict.fromkeys(ref.object() for ref in warp.samples.controls))
    with preview.paused(context):
        controls = warp.samples.controls
        snapshot = ActionSnapshot(owners, controls)
        created = ensure_sources(ob.spacewarp, owners, controls)
        finished = False
        try:
            # Every bake starts again from the source, never from a warped result.
            if not sources_in_place:
                restore_sources(ob.spacewarp, remove_created=False)
            between = _between(context, ob, warp, settings)
            report: BakeReport = yield from bake_steps(context, warp, settings, between)
            finished = True
        except NonFiniteKeys as error:  # every action is put back (finally)
            raise InputError(f"Nothing baked: {error}") from None
        finally:
            if not finished:
                snapshot.restore()
                forget_sources(ob.spacewarp, created)
            snapshot.discard()
    report.unchanged = why_unchanged(warp, settings, report)
    report.captured = json.loads(ob.get(CAPTURED_KEY, "{}"))
    if report.unchanged:
        forget_sources(ob.spacewarp, created)  # nothing written: no source copy to keep
    else:
        _forget_revert(ob)
    ob.spacewarp.report = report.as_text()
    remember_written(ob, report)
    remember_plants(ob, report.plants)
    return report


def why_unchanged(warp: WarpSolution, settings: BakeSettings, report: BakeReport) -> str:
    """Why a bake wrote no channel, for the user; "" when it wrote some."""
    if any(c.channels_written for c in report.controls):
        return ""
    if not warp.largest_point_move > 1e-6:  # float32 round-off of a rewritten rest grid
        return (
            "the lattice's points are at rest in the lattice object, so its warp is the "
            "identity (moving, rotating or scaling the lattice object moves the region it "
            "warps, not the motion): move its points in Edit Mode, or key them, to warp"
        )
    locked = locked_controls(report, settings)
    if locked:
        return (
            f"the controls are locked: {locked}, so nothing was baked; unlock those channels "
            "(the lock icons by Location, Rotation and Scale, or the F-curves' locks in the "
            "Graph Editor) and bake again"
        )
    tolerances = (
        f"{report.length(settings.location_tolerance)}, {settings.rotation_tolerance:g} deg"
    )
    text = f"the warp moves the controls less than the tolerances ({tolerances}) where they are"
    if report.outside_frames:
        text += f" (outside the lattice on some frames: {', '.join(report.outside_frames)})"
    return text + "; move the lattice's points where the controls pass"


def locked_controls(report: BakeReport, settings: BakeSettings) -> str:
    """The controls whose locks (or drivers, constraints) kept them from their
    warped targets by more than the tolerances, each with what holds it
    ("Rig:Hips (location partly locked or driven)"); "" for none."""
    missed = set(report.missed(settings.location_tolerance, settings.rotation_tolerance))
    return ", ".join(
        f"{c.label} ({'; '.join(c.notes)})" for c in report.controls if c.label in missed
    )


def _between(
    context: bpy.types.Context, ob: bpy.types.Object, warp: WarpSolution, settings: BakeSettings
):
    """The warp at quarter frames of the controls a bake leaves sparse, from the
    source (evaluated before anything is written), or None."""
    if not settings.sparse:
        return None
    samples = warp.samples
    risky = set(controls_at_risk(samples))
    # Mocap keeps its keys on every frame: between them it plays as it did.
    dense = settings.mode == "KEEP_KEYS"
    refs = [
        ref
        for ref in samples.controls
        if ref not in risky and not (dense and keyed_on_every_frame(ref, samples.frames))
    ]
    return warp_between(context, ob, samples, refs, plant_setup_of(ob))


def bake(
    context: bpy.types.Context,
    ob: bpy.types.Object,
    settings: BakeSettings,
    progress: Callable[[int, int], None] | None = None,
    sources_in_place: bool = False,
    prepared: dict | None = None,
) -> BakeReport:
    """Bake the warp of Spacewarp lattice ``ob`` to the end (see ``start_bake``);
    ``progress(done, total)`` after each step. Returns the report."""
    return run_steps(start_bake(context, ob, settings, sources_in_place, prepared), progress)


def missing_sources(ob: bpy.types.Object) -> list[str]:
    """Objects whose source copy is gone (deleted or renamed away), by name."""
    return [
        entry.target.name
        for entry in ob.spacewarp.sources
        if entry.target is not None and entry.action is not None and entry.source is None
    ]


def revert(ob: bpy.types.Object) -> int:
    """Give the controls of Spacewarp lattice ``ob`` their source animation back,
    exactly. InputError (nothing changed) when nothing was baked or a source
    copy is missing. Returns the number of objects restored."""
    if layer.lattice_layers(ob):
        ob[REVERTED_KEY] = True
        return layer.revert_layers(ob)  # the source was never changed
    if not len(ob.spacewarp.sources):
        raise InputError(f"'{ob.name}' has not baked anything: nothing to revert")
    if ob.get(REVERTED_KEY):
        raise InputError(
            f"'{ob.name}' has not baked anything since its last revert: nothing to revert"
        )
    missing = missing_sources(ob)
    if missing:
        raise InputError(
            f"Nothing reverted: the source copy of {', '.join(missing)} is missing "
            f"(an action named '<action>.spacewarp_source' was deleted or unlinked)"
        )
    with layer.sources_active([entry.target for entry in ob.spacewarp.sources]):
        restore_sources(ob.spacewarp)  # an applied layer's source, under other layers
    ob[REVERTED_KEY] = True
    return len(ob.spacewarp.sources)
