"""Setting frames in Spacewarp's own frame loops (capture, animated lattices,
corrections): the frame and subframe pair, evaluating only what is needed, and
the "no live preview reacts" state those loops hold.

Every module with a frame loop imports this one; the live preview reads
``suspended``, its handlers ``is_suspended``. Nothing here imports another
Spacewarp module.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence

import bpy

import numpy as np

_suspended = 0


@contextlib.contextmanager
def suspended() -> Iterator[None]:
    """No live preview reacts within the block (Spacewarp's own frame loops)."""
    global _suspended
    _suspended += 1
    try:
        yield
    finally:
        _suspended -= 1


def is_suspended() -> bool:
    """Whether some frame loop holds ``suspended`` now."""
    return _suspended > 0


def set_frame(scene: bpy.types.Scene, frame: float) -> None:
    """Evaluate ``scene`` at ``frame``, a whole or fractional frame number."""
    whole = int(np.floor(frame))
    scene.frame_set(whole, subframe=float(frame - whole))


@contextlib.contextmanager
def evaluating_only(scene: bpy.types.Scene, objects: Sequence[bpy.types.Object]) -> Iterator[None]:
    """Within the block, the depsgraph evaluates only ``objects`` and what they
    depend on: every other object is disabled in viewports, which Blender skips
    unless something visible depends on it (a skinned body, props). Restores
    every visibility flag and the current frame on exit. No live preview reacts
    to the frames set within."""
    keep = {ob.name for ob in objects}
    changed = []
    for ob in scene.objects:
        want_hidden = ob.name not in keep
        if ob.hide_viewport != want_hidden and ob.library is None:
            changed.append((ob, ob.hide_viewport))
            ob.hide_viewport = want_hidden
    frame, subframe = scene.frame_current, scene.frame_subframe
    with suspended():
        try:
            yield
        finally:
            for ob, hidden in changed:
                ob.hide_viewport = hidden
            scene.frame_set(frame, subframe=subframe)
