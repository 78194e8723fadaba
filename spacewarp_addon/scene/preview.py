"""Live preview: while it is on, the controls of a Spacewarp lattice play and
scrub as warped, and follow every edit of the lattice, without touching their
F-curves. The warped channels of the whole range are cached and recomputed when
the lattice changes (the samples never move and the FFD is linear in its points,
so an edit costs one small product per chunk plus the channel solve); each frame
change then only sets the cached values.
"""

from __future__ import annotations

import contextlib
from itertools import groupby
from operator import itemgetter

import bpy

import numpy as np

from ..kernel import MatrixWarp
from ..kernel.channels import rotation_path
from .actions import channelbag
from .capture import SampleSet
from .controls import TRANSFORM_CHANNELS
from .frames import suspended
from .lattice_object import SAMPLES_KEY, is_animated, kernel_lattice, point_array, warp_options
from .plants import plant_setup_of, planted_targets, stored_contacts
from .warp import KEEP_AXIS, Solver, lattices_at, warp_targets


def _lattice_key(lattice) -> bytes:
    return lattice.matrix_world.tobytes() + lattice.points.tobytes()


class Preview:
    """The live preview of one Spacewarp lattice object."""

    def __init__(self, lattice_object):
        self.name = lattice_object.name
        settings = lattice_object.spacewarp
        self.options = warp_options(settings)
        self.keep_axis = KEEP_AXIS[settings.orthogonalize]
        self.samples = SampleSet.from_idprop(lattice_object[SAMPLES_KEY])
        self.frames = self.samples.frames
        self.world = self.samples.world_matrices()
        self.solver = Solver(self.samples)
        self.plants = plant_setup_of(lattice_object)
        self._warp = None
        self._rest = None
        self._owners = {}
        self._written: dict = {}  # (ref, channel) -> the values last set
        #: The objects whose channels the preview sets.
        self.owners = {ref.object_name for ref in self.samples.controls}
        self._key = None
        self.solutions = None
        self._static = self._static_values()

    @property
    def lattice_object(self):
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

    def refresh(self, context, whole_range: bool = True, depsgraph=None) -> None:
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
            else:
                # Within a depsgraph handler its depsgraph is already evaluated.
                graph = depsgraph or context.evaluated_depsgraph_get()
                lattices = [self._read(ob, graph)]
                self._key = None  # the whole range is stale now
            targets, _, _ = warp_targets(lattices, self.world[index : index + 1], self.keep_axis)
            targets = self._planted(ob, targets, lattices, [index])
            self._set(index, self.solver.solve(targets, [index]))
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
        except ValueError:  # the rest lattice changed (resolution, object's rest box)
            self._warp = MatrixWarp(lattice, self.world.reshape(-1, 4, 4), self.keep_axis)
            warped = self._warp.warp(lattice).matrices
        targets = self._planted(ob, warped.reshape(self.world.shape), [lattice], None)
        self._set(None, self.solver.solve(targets))
        self._key = key

    def _planted(self, ob, targets, lattices, rows):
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

    def _set(self, index, solutions) -> None:
        """Keep the solutions and, per control, the components to set: over the
        range the ones the warp changes (the others keep playing from their
        F-curves between frames); at one frame every writable one (the same
        values, without a comparison per control on each edit)."""
        changes = []
        for s in solutions:
            components = []
            listed = s.changed_components() if index is None else _writable_components(s)
            # Listed channel by channel.
            for name, items in groupby(listed, key=itemgetter(0)):
                items = list(items)
                width = 3 if name in ("location", "scale") else s.channels.rotation.shape[1]
                # A whole vector is set in one go, a part component by component.
                indices = None if len(items) == width else [i for _, i, _ in items]
                components.append((name, indices, [values for *_, values in items]))
            changes.append((s.ref, components))
        self.solutions = (index, changes)

    def _read(self, ob, depsgraph):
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

    def apply(self, context) -> None:
        """Set the controls' channels to their warped values at the current frame."""
        if self.solutions is None:
            return
        frame = context.scene.frame_current + context.scene.frame_subframe
        index = self.frame_index(frame)
        if index is None:
            return
        start, changes = self.solutions
        row = 0 if start is not None else index
        if start is not None and start != index:
            return
        try:
            self._set_values(changes, row)
        except ReferenceError:  # undo or a reload replaced the data: look it up again
            self._owners.clear()
            self._set_values(changes, row)

    def forget_data(self) -> None:
        """Drop every reference to Blender data (after undo, redo or a reload)."""
        self._owners.clear()
        self._written.clear()

    def _set_values(self, changes, row) -> None:
        owners = self._owners
        for ref, components in changes:
            owner = owners.get(ref)
            if owner is None:
                owner = owners[ref] = ref.transform_owner()
            for name, indices, values in components:
                if indices is None:
                    setattr(owner, name, [v[row] for v in values])
                else:
                    vector = getattr(owner, name)
                    for i, v in zip(indices, values, strict=True):
                        vector[i] = v[row]
            # What it shows now, set or played: an edit differs from it.
            for name in ("location", rotation_path(owner.rotation_mode), "scale"):
                self._written[(ref, name)] = tuple(getattr(owner, name))

    def moved_controls(self) -> list:
        """Controls whose channels differ from what the preview last set: the
        animator moved them (in the viewport) since."""
        moved = []
        for (ref, name), values in self._written.items():
            try:
                now = getattr(self._owners.get(ref) or ref.transform_owner(), name)
            except (ReferenceError, ValueError):
                continue
            if ref not in moved and any(
                abs(a - b) > 1e-5 for a, b in zip(now, values, strict=True)
            ):
                moved.append(ref)
        return moved

    def restore(self, context) -> None:
        """Give every control its source state: static channels their values,
        animated ones what their F-curves say at the current frame."""
        for (ref, name, i), value in self._static.items():
            with contextlib.suppress(ReferenceError, ValueError):
                getattr(ref.transform_owner(), name)[i] = value
        scene = context.scene
        with suspended():
            scene.frame_set(scene.frame_current, subframe=scene.frame_subframe)


def _writable_components(solution) -> list:
    """(channel path, index, values (F,)) of every writable component of a
    control's solution, channel by channel."""
    channels = solution.channels
    out = []
    for path, values in (
        ("location", channels.location),
        (channels.rotation_path, channels.rotation),
        ("scale", channels.scale),
    ):
        mask = solution.writable[path]
        out += [(path, i, values[:, i]) for i in range(values.shape[1]) if mask[i]]
    return out


#: Running previews, by lattice object name.
running: dict[str, Preview] = {}


def start(context, lattice_object) -> Preview:
    preview = running.get(lattice_object.name)
    if preview is None:
        preview = running[lattice_object.name] = Preview(lattice_object)
    preview.refresh(context)
    preview.apply(context)
    return preview


def stop(context, name: str) -> None:
    preview = running.pop(name, None)
    if preview is not None:
        preview.restore(context)


def stop_all(context) -> None:
    for name in list(running):
        stop(context, name)


@contextlib.contextmanager
def paused(context):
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
