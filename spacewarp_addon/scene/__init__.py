"""Blender adapters: plain functions between Blender data and the kernel, no UI."""
