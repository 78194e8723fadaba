# SPDX-License-Identifier: GPL-3.0-or-later
"""Spacewarp: reshape existing motion by warping the space it moves through.

Installed as an extension this package is imported as ``bl_ext.<repo>.spacewarp``,
so everything inside it is imported relatively. The user interface is imported
when the add-on registers, which keeps ``kernel`` importable without Blender.
"""


def _ui_modules():
    from .ui import operators, overlay, panels, preview, properties

    # Preferences and property groups first: operators, panels, the preview
    # handlers and the overlay read them.
    return (properties, operators, panels, preview, overlay)


def register() -> None:
    for module in _ui_modules():
        module.register()


def unregister() -> None:
    for module in reversed(_ui_modules()):
        module.unregister()
