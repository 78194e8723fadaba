"""Drawing the warnings in the 3D View with the ``gpu`` module. Only the upload
and draw happen here; the geometry comes from scene/diagnostics/overlay.py. Nothing is
registered in background mode, where ``gpu`` is unavailable."""

import bpy

from ..kernel.overlay import OverlayGeometry
from ..scene.diagnostics.warnings import warning_geometry
from ..scene.lattice.lattice_object import is_spacewarp_lattice
from .properties import overlay_colors, stretch_thresholds

_handle = None
_shaders = {}


def _shader(name: str):
    # Created on first draw: creating shaders at import or register fails headless.
    import gpu

    if name not in _shaders:
        _shaders[name] = gpu.shader.from_builtin(name)
    return _shaders[name]


def _draw_geometry(geometry: OverlayGeometry):
    if len(geometry.lines):
        _draw_lines(geometry)
    if not len(geometry.point_positions):
        return
    _draw_points(geometry)


def _draw_lines(geometry: OverlayGeometry):
    from gpu_extras.batch import batch_for_shader

    lines = _shader("POLYLINE_SMOOTH_COLOR")
    region = bpy.context.region
    lines.uniform_float("viewportSize", (region.width, region.height))
    lines.uniform_float("lineWidth", 1.5)
    batch = batch_for_shader(
        lines,
        "LINES",
        {"pos": geometry.line_positions.tolist(), "color": geometry.line_colors.tolist()},
        indices=geometry.lines.tolist(),
    )
    batch.draw(lines)


def _draw_points(geometry: OverlayGeometry):
    import gpu
    from gpu_extras.batch import batch_for_shader

    points = _shader("POINT_FLAT_COLOR")
    gpu.state.point_size_set(5.0)
    batch = batch_for_shader(
        points,
        "POINTS",
        {"pos": geometry.point_positions.tolist(), "color": geometry.point_colors.tolist()},
    )
    batch.draw(points)


def _draw():
    import gpu

    context = bpy.context
    ob = context.active_object
    if not is_spacewarp_lattice(ob):
        return
    if not ob.spacewarp.show_warnings:
        return
    geometry = warning_geometry(context, ob, stretch_thresholds(context), overlay_colors(context))
    if geometry is None:
        return
    gpu.state.blend_set("ALPHA")
    for part in geometry:
        _draw_geometry(part)
    gpu.state.blend_set("NONE")


def register() -> None:
    global _handle
    if bpy.app.background:
        return
    _handle = bpy.types.SpaceView3D.draw_handler_add(_draw, (), "WINDOW", "POST_VIEW")


def unregister() -> None:
    global _handle
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None
    _shaders.clear()
