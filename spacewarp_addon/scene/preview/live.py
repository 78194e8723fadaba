"""Live preview: while it is on, the controls of a Spacewarp lattice play and
scrub as warped, and follow every edit of the lattice, without touching their
F-curves. The warped channels of the whole range are cached and recomputed when
the lattice changes (the samples never move and the FFD is linear in its points,
so an edit costs one small product per chunk plus the channel solve); each frame
change then only sets the cached values.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence

import bpy

import numpy as np

from ...kernel import Lattice, MatrixWarp
from ...kernel.errors import RestLatticeChanged
from ..blender.actions import channelbag
from ..blender.controls import TRANSFORM_CHANNELS
from ..blender.frames import suspended
from ..capture.samples import stored_samples
from ..feet.plants import plant_setup_of, planted_targets, stored_contacts
from ..lattice.lattice_object import (
    is_animated,
    kernel_lattice,
    lattices_at,
    point_array,
    warp_options,
)
from ..solve.warp import KEEP_AXIS, Solver, changed_masks, warp_targets
from ._channel_writes import ChannelWrites


def _lattice_key(lattice: Lattice) -> bytes:
    return lattice.matrix_world.tobytes() + lattice.points.tobytes()


class Preview:
    """The live preview of one Spacewarp lattice object (InputError when it
    holds no captured motion)."""

    def __init__(self, lattice_object: bpy.types.Object):
        self.name = lattice_object.name
        settings = lattice_object.spacewarp
        self.options = warp_options(settings)
        self.keep_axis = KEEP_AXIS[settings.orthogonalize]
        self.samples = stored_samples(lattice_object)
        self.frames = self.samples.frames
        self.world = self.samples.world_matrices()
        self.solver = Solver(self.samples)
        self.plants = plant_setup_of(lattice_object)
        self._warp = None
        self._frame_weights = None  # (frame index, MatrixWarp) of the current frame
        self._rest = None
        self._lookups: dict = {}  # of Blender's data, for ChannelWrites
        #: The objects whose channels the preview sets.
        self.owners = {ref.object_name for ref in self.samples.controls}
        self._key = None
        self.solutions = None
        self._static = self._static_values()

    @property
    def lattice_object(self) -> bpy.types.Object | None:
        return bpy.data.objects.get(self.name)

    def _static_values(self) -> dict:
        """Current values of every channel component without an F-curve, which a
        preview may set and must give back."""
        out = {}
        for ref in self.samples.controls:
            owner = ref.transform_owner()
            bag = channelbag(ref.object(), create=False)
            prefix = ref.data_path_prefix
            for name in TRANSFORM_CHANNELS:
                for i, value in enumerate(getattr(owner, name)):
                    if bag is None or bag.fcurves.find(prefix + name, index=i) is None:
                        out[(ref, name, i)] = value
        return out

    def refresh(
        self,
        context: bpy.types.Context,
        whole_range: bool = True,
        depsgraph: bpy.types.Depsgraph | None = None,
    ) -> None:
        """Recompute the warped channels if the lattice changed since last time:
        of the whole range (cached for scrubbing), or with ``whole_range`` False
        of the current frame only (what an edit must show at once; the range
        follows at the next frame change). An animated lattice is always read
        at the current frame only."""
        ob = self.lattice_object
        if ob is None:
            return
        frame = context.scene.frame_current
        index = self.frame_index(frame)
        # FK legs kept planted need the whole range (contacts, the root's
        # lowering eased over frames); IK feet need nothing through a still
        # lattice, and an animated one shows everything frame by frame.
        planted = bool(self.plants.legs)
        if is_animated(ob) or not (whole_range or planted):
            if index is None:
                return
            if is_animated(ob):
                lattices = lattices_at(context, ob, [frame], **self.options)
                targets, _, _ = warp_targets(
                    lattices, self.world[index : index + 1], self.keep_axis
                )
            else:
                # Within a depsgraph handler its depsgraph is already evaluated.
                graph = depsgraph or context.evaluated_depsgraph_get()
                lattices = [self._read(ob, graph)]
                self._key = None  # the whole range is stale now
                targets = self._frame_warp(index, lattices[0])
            targets = self._planted(ob, targets, lattices, [index])
            self._set(index, self.solver.solve(targets, [index], achieved=False))
            return
        lattice = self._read(ob, depsgraph or context.evaluated_depsgraph_get())
        # Edited contacts or plants switched show at once too.
        key = (
            _lattice_key(lattice)
            + repr((ob.spacewarp.plants, stored_contacts(ob.spacewarp))).encode()
        )
        if key == self._key and self.solutions is not None and self.solutions[0] is None:
            return
        if self._warp is None:
            self._warp = MatrixWarp(lattice, self.world.reshape(-1, 4, 4), self.keep_axis)
        try:
            warped = self._warp.warp(lattice).matrices
        except RestLatticeChanged:  # resolution, the object's rest box
            self._warp = MatrixWarp(lattice, self.world.reshape(-1, 4, 4), self.keep_axis)
            warped = self._warp.warp(lattice).matrices
        targets = self._planted(ob, warped.reshape(self.world.shape), [lattice], None)
        self._set(None, self.solver.solve(targets, achieved=False))
        self._key = key

    def _frame_warp(self, index: int, lattice: Lattice) -> np.ndarray:
        """(1, C, 4, 4) the warped world matrices at frame ``index``: while the
        animator edits at one frame, its weights are computed once."""
        cached = self._frame_weights
        if cached is None or cached[0] != index:
            cached = (index, MatrixWarp(lattice, self.world[index], self.keep_axis))
            self._frame_weights = cached
        try:
            return cached[1].warp(lattice).matrices[None]
        except RestLatticeChanged:  # resolution, the object's rest box
            self._frame_weights = None
            return self._frame_warp(index, lattice)

    def _planted(
        self,
        ob: bpy.types.Object,
        targets: np.ndarray,
        lattices: Sequence[Lattice],
        rows: np.ndarray,
    ):
        """The targets with the feet kept planted as the lattice says now."""
        if not (self.plants.legs or self.plants.ik_feet):
            return targets
        settings = ob.spacewarp
        planted, _ = planted_targets(
            self.samples,
            targets,
            self.plants,
            stored_contacts(settings),
            settings.plants,
            lattices,
            self.keep_axis,
            rows,
            world=self.world,
        )
        return planted

    def _set(self, index: int, solutions: dict) -> None:
        """Keep the solutions' channels to set: over the range the components
        the warp changes (the others keep playing from their F-curves between
        frames); at one frame every writable one (the same values, without a
        comparison per control on each edit)."""
        components = []
        changed = changed_masks(solutions) if index is None else [None] * len(solutions)
        for s, moved in zip(solutions, changed, strict=True):
            channels = s.channels
            listed = []
            start = 0
            for path, values in (
                ("location", channels.location),
                (channels.rotation_path, channels.rotation),
                ("scale", channels.scale),
            ):
                mask = s.writable[path]
                width = len(mask)
                if moved is not None:
                    mask = moved[start : start + width]
                start += width
                listed.append((path, values, mask))
            components.append((s.ref, listed))
        self.solutions = (index, ChannelWrites(components, self._lookups))

    def _read(self, ob: bpy.types.Object, depsgraph: bpy.types.Depsgraph | None):
        """The lattice as evaluated, its rest points read once."""
        data = ob.data
        shape = (data.points_u, data.points_v, data.points_w)
        if self._rest is None or self._rest.shape[:3] != shape:
            self._rest = point_array(data.points, "co", shape)
        return kernel_lattice(ob, depsgraph, rest=self._rest, **self.options)

    def frame_index(self, frame: float) -> int | None:
        """Index of ``frame`` in the captured frames; None outside the range."""
        if frame < self.frames[0] - 1e-6 or frame > self.frames[-1] + 1e-6:
            return None
        return int(np.argmin(np.abs(self.frames - frame)))

    def apply(self, context: bpy.types.Context) -> None:
        """Set the controls' channels to their warped values at the current frame."""
        if self.solutions is None:
            return
        frame = context.scene.frame_current + context.scene.frame_subframe
        index = self.frame_index(frame)
        if index is None:
            return
        start, writes = self.solutions
        if start is not None and start != index:
            return
        writes.apply(0 if start is not None else index)

    def forget_data(self) -> None:
        """Drop every reference to Blender data (after undo, redo or a reload)."""
        self._lookups.clear()

    def moved_controls(self) -> list:
        """Controls whose channels differ from what the preview last showed: the
        animator moved them (in the viewport) since."""
        return [] if self.solutions is None else self.solutions[1].moved()

    def restore(self, context: bpy.types.Context) -> None:
        """Give every control its source state: static channels their values,
        animated ones what their F-curves say at the current frame."""
        for (ref, name, i), value in self._static.items():
            with contextlib.suppress(ReferenceError, ValueError):
                getattr(ref.transform_owner(), name)[i] = value
        scene = context.scene
        with suspended():
            scene.frame_set(scene.frame_current, subframe=scene.frame_subframe)


#: Running previews, by lattice object name.
running: dict[str, Preview] = {}


def start(context: bpy.types.Context, lattice_object: bpy.types.Object) -> Preview:
    preview = running.get(lattice_object.name)
    if preview is None:
        preview = running[lattice_object.name] = Preview(lattice_object)
    preview.refresh(context)
    preview.apply(context)
    return preview


def stop(context: bpy.types.Context, name: str) -> None:
    preview = running.pop(name, None)
    if preview is not None:
        preview.restore(context)


def stop_all(context: bpy.types.Context) -> None:
    for name in list(running):
        stop(context, name)


@contextlib.contextmanager
def paused(context: bpy.types.Context) -> Iterator[None]:
    """Every preview off (source state) within the block, back on after it."""
    names = list(running)
    stop_all(context)
    try:
        with suspended():
            yield
    finally:
        for name in names:
            ob = bpy.data.objects.get(name)
            if ob is not None and ob.spacewarp.preview:
                start(context, ob)
