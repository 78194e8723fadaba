"""The lattice: Blender lattice objects to kernel lattices at each frame and
back (lattice_object), solved to meet pins (pins) or to lay the motion along a
path (paths), from and to warp presets (presets)."""
