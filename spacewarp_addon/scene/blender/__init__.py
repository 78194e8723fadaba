"""Blender's data as the rest of scene/ needs it: the API differences between
Blender 4.5 and 5.0 (compat), slotted actions and their keys (actions), the
controls and their channels (controls), setting frames (frames), settings
collections (lists)."""
