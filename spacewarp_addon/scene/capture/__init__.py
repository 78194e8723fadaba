"""The controls' motion as Blender plays it: SampleSet, world matrices (F, C, 4,
4) over the range, kept on the lattice object (samples); read from the F-curves
where they decide it (fcurves), bones below constraints posed in NumPy from
them (constraint_model), else frame by frame."""
