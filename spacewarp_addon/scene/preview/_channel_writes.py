"""Setting many controls' transform channels at once, as the live preview does
at every frame change and lattice edit.

Pose bones are set an armature and a channel at a time: one ``foreach_get`` and
one ``foreach_set`` for all of an armature's bones (Blender stores the channels
as float32), instead of an RNA call per bone and channel; the armature is then
tagged for the depsgraph as a bone's own update would. Objects are set one by
one. Components that must not change (locked, driven, unchanged by the warp)
keep what they show.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import bpy

import numpy as np

from ..blender.controls import CHANNEL_WIDTHS, ControlRef

#: Channel values that differ by more than this count as moved by hand.
MOVED = 1e-5


@dataclass
class _Block:
    """One channel of some controls of one object: the bones of an armature, or
    the object itself.

    Attributes:
        object_name: the armature or the object. path: the channel.
        refs: (n,) the controls. bones: (n,) their bone names, None for an object.
        values: (F, n, width) the values to set, per frame. mask: (n, width)
            which components to set. shown: (n, width) what the controls showed
            after the last ``apply`` (set or played), None before it.
    """

    object_name: str
    path: str
    refs: list[ControlRef]
    bones: list[str] | None
    values: np.ndarray
    mask: np.ndarray
    shown: np.ndarray | None = None
    rows: np.ndarray | None = field(default=None, repr=False)


class ChannelWrites:
    """Values for the channels of many controls over some frames, set a frame
    (``row``) at a time."""

    def __init__(self, components: Sequence[tuple], lookups: dict | None = None):
        """``components``: per control, (ref, [(channel path, values (F, width),
        mask (width,) of components to set)]), every transform channel listed
        (a mask of False keeps the channel as it plays, but watches it).
        ``lookups``: a dict kept by the caller between writes of the same
        controls (bone rows, buffers); cleared when Blender's data is rebuilt."""
        grouped: dict = {}
        for ref, channels in components:
            for path, values, mask in channels:
                key = (ref.object_name, path, ref.is_bone)
                grouped.setdefault(key, []).append((ref, values, mask))
        self.blocks = []
        for (name, path, is_bone), items in grouped.items():
            refs = [ref for ref, _, _ in items]
            values = np.stack([v for _, v, _ in items], axis=1)
            mask = np.stack([np.asarray(m, dtype=bool) for _, _, m in items])
            bones = [ref.bone_name for ref in refs] if is_bone else None
            self.blocks.append(_Block(name, path, refs, bones, values, mask))
        self._lookups = {} if lookups is None else lookups

    def apply(self, row: int) -> None:
        """Set every block's components to their values at ``row``."""
        tagged = set()
        for block in self.blocks:
            ob = bpy.data.objects.get(block.object_name)
            if ob is None:
                continue
            wanted = block.values[row]
            if block.bones is None:
                block.shown = _set_object(ob, block.path, wanted[0], block.mask[0])[None]
                continue
            view = self._read(ob, block)
            shown = view[block.rows]
            if block.mask.any():
                shown = np.where(block.mask, wanted, shown).astype(np.float32)
                view[block.rows] = shown
                ob.pose.bones.foreach_set(block.path, view.ravel())
                tagged.add(ob)
            block.shown = shown
        for ob in tagged:
            ob.update_tag(refresh={"DATA"})  # what a pose bone's own update does

    def moved(self) -> list[ControlRef]:
        """Controls whose channels differ from what the last ``apply`` showed:
        the animator moved them since."""
        moved = []
        for block in self.blocks:
            ob = bpy.data.objects.get(block.object_name)
            if ob is None or block.shown is None:
                continue
            if block.bones is None:
                now = np.array(getattr(ob, block.path), dtype=float)[None]
            else:
                now = self._read(ob, block)[block.rows]
            differs = (np.abs(now - block.shown) > MOVED).any(axis=1)
            moved += [ref for ref, d in zip(block.refs, differs, strict=True) if d]
        return list(dict.fromkeys(moved))

    def _read(self, ob: bpy.types.Object, block: _Block) -> np.ndarray:
        """(bones, width) float32 the armature's channel ``block.path``, every bone."""
        bones = ob.pose.bones
        if block.rows is None:
            key = (ob.name, tuple(block.bones))
            rows = self._lookups.get(key)
            if rows is None:
                rows = self._lookups[key] = np.array([bones.find(n) for n in block.bones])
            if (rows < 0).any():  # bones gone since: nothing to set on them
                kept = rows >= 0
                block.refs = [r for r, k in zip(block.refs, kept, strict=True) if k]
                block.bones = [b for b, k in zip(block.bones, kept, strict=True) if k]
                block.values, block.mask = block.values[:, kept], block.mask[kept]
                rows = rows[kept]
            block.rows = rows
        size = len(bones) * CHANNEL_WIDTHS[block.path]
        buffer = self._lookups.get((ob.name, block.path))
        if buffer is None or len(buffer) != size:
            buffer = self._lookups[(ob.name, block.path)] = np.empty(size, dtype=np.float32)
        bones.foreach_get(block.path, buffer)
        return buffer.reshape(len(bones), -1)


def _set_object(
    ob: bpy.types.Object, path: str, values: np.ndarray, mask: np.ndarray
) -> np.ndarray:
    """Set the components ``mask`` of an object's channel; what it shows then."""
    if mask.all():
        setattr(ob, path, values)
    elif mask.any():
        vector = getattr(ob, path)
        for i in np.flatnonzero(mask):
            vector[i] = values[i]
    return np.array(getattr(ob, path), dtype=float)
