"""The lattice: Blender lattice objects to kernel lattices at each frame and
back (lattice_object), solved to meet pins or lay the motion along a path
(pins), from and to warp presets (presets)."""
