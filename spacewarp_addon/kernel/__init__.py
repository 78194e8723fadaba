"""Spacewarp's numerical kernel: pure NumPy, float64, no bpy and no mathutils.

Vectorized over any number of points or matrices at once (all controls times
all frames in one call).
"""

from .basis import INTERPOLATIONS, OUTSIDE_MODES
from .ffd import FFDWeights, deform, evaluate, jacobian
from .lattice import Lattice
from .rotation import FOLD_TOLERANCE, gram_schmidt_rotation, polar_rotation
from .stretch import (
    StretchReport,
    StretchThresholds,
    cell_stretch,
    point_stretch,
    principal_stretches,
)
from .warp import MatrixWarp, WarpedMatrices, warp_matrices

__all__ = [
    "FOLD_TOLERANCE",
    "INTERPOLATIONS",
    "OUTSIDE_MODES",
    "FFDWeights",
    "Lattice",
    "MatrixWarp",
    "StretchReport",
    "StretchThresholds",
    "WarpedMatrices",
    "cell_stretch",
    "deform",
    "evaluate",
    "gram_schmidt_rotation",
    "jacobian",
    "point_stretch",
    "polar_rotation",
    "principal_stretches",
    "warp_matrices",
]
