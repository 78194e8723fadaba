"""Handlers that keep the live preview in step with frame changes, lattice
edits, saving and loading."""

import sys

import bpy
from bpy.app.handlers import persistent

from ..kernel.errors import InputError
from ..scene.blender import frames
from ..scene.lattice.lattice_object import is_spacewarp_lattice
from ..scene.lattice.pins import pin_where_it_is, solve_live
from ..scene.preview import live as preview


def _lattice_ids(name: str):
    ob = bpy.data.objects.get(name)
    return {ob.name, ob.data.name} if ob is not None and ob.data is not None else set()


@persistent
def _on_frame_change(scene: bpy.types.Scene, depsgraph: bpy.types.Depsgraph | None = None):
    if frames.is_suspended():
        return
    context = bpy.context
    for p in list(preview.running.values()):
        p.refresh(context, depsgraph=depsgraph)
        p.apply(context)


def _pin_moved(context: bpy.types.Context, p: preview.Preview, updated: set) -> bool:
    """Pins for the controls the animator moved while the preview shows them
    (instead of keying them), solved at once; whether any was."""
    if not (updated & p.owners):
        return False  # no control touched (a lattice edit)
    ob = bpy.data.objects.get(p.name)
    if ob is None or not ob.spacewarp.pin_moves:
        return False
    moved = p.moved_controls()
    for ref in moved:
        try:
            pin_where_it_is(context, ob, ref)
        except InputError:  # not pinnable there (outside the lattice's frames): no pin
            continue
    return bool(moved) and solve_live(context, ob) is not None


@persistent
def _on_depsgraph_update(scene: bpy.types.Scene, depsgraph: bpy.types.Depsgraph):
    if frames.is_suspended() or not preview.running:
        return
    updated = {u.id.original.name for u in depsgraph.updates if u.id is not None}
    context = bpy.context
    for name, p in list(preview.running.items()):
        with frames.suspended():
            pinned = _pin_moved(context, p, updated)
        if pinned or updated & _lattice_ids(name):
            with frames.suspended():
                # The current frame at once; the whole range at the next frame change.
                p.refresh(context, whole_range=False, depsgraph=depsgraph)
                p.apply(context)


@persistent
def _on_save_pre(*_):
    # Never save a half-warped scene: the file holds the source or baked state.
    context = bpy.context
    for p in preview.running.values():
        p.restore(context)


@persistent
def _on_save_post(*_):
    context = bpy.context
    for p in preview.running.values():
        p.apply(context)


@persistent
def _on_undo_redo(*_):
    # Undo rebuilds Blender's data: Python references to it must not be reused.
    for p in preview.running.values():
        p.forget_data()
    _on_frame_change(bpy.context.scene)


@persistent
def _on_load_post(*_):
    preview.running.clear()
    context = bpy.context
    for ob in bpy.data.objects:
        if is_spacewarp_lattice(ob) and ob.spacewarp.preview:
            _start(context, ob)


_HANDLERS = (
    (bpy.app.handlers.frame_change_post, _on_frame_change),
    (bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
    (bpy.app.handlers.save_pre, _on_save_pre),
    (bpy.app.handlers.save_post, _on_save_post),
    (bpy.app.handlers.load_post, _on_load_post),
    (bpy.app.handlers.undo_post, _on_undo_redo),
    (bpy.app.handlers.redo_post, _on_undo_redo),
)


def _report_error(context: bpy.types.Context, message: str) -> None:
    """An error for the user where no operator reports it: a popup in the
    window, or a line on stderr without one (background)."""
    if bpy.app.background or getattr(context, "window", None) is None:
        print(f"Spacewarp: {message}", file=sys.stderr)
        return
    context.window_manager.popup_menu(
        lambda menu, _context: menu.layout.label(text=message), title="Spacewarp", icon="ERROR"
    )


def _start(context: bpy.types.Context, ob: bpy.types.Object) -> None:
    """Start the live preview of lattice ``ob``; where its input cannot be
    warped the preview is switched off again (the controls as they were) and
    the user told why."""
    try:
        preview.start(context, ob)
    except InputError as error:
        preview.stop(context, ob.name)
        ob.spacewarp.preview = False  # its update callback stops nothing more
        _report_error(context, f"Live preview off: {error}")


def toggle(settings: bpy.types.PropertyGroup, context: bpy.types.Context) -> None:
    """Update callback of ``SpacewarpSettings.preview``."""
    ob = settings.id_data
    if settings.preview:
        _start(context, ob)
    else:
        preview.stop(context, ob.name)


def register() -> None:
    for handlers, function in _HANDLERS:
        if function not in handlers:
            handlers.append(function)


def unregister() -> None:
    preview.stop_all(bpy.context)
    for handlers, function in _HANDLERS:
        if function in handlers:
            handlers.remove(function)
