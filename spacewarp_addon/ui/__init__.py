"""Operators, panels, properties: the Blender user interface of Spacewarp."""
