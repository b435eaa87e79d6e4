"""A Blender object's Gaussians in world space (the numpy work is ``Gaussians.transformed``).

Quaternions are wxyz (docs/conventions.md). An object's ``matrix_world`` is
``world_from_object [4, 4]``; Gaussians stored in a Blender object are in object space.
"""

from __future__ import annotations

import numpy as np

from ..core.gaussians import Gaussians, split_similarity


def transform_gaussians(g: Gaussians, world_from_object: np.ndarray) -> tuple[Gaussians, bool]:
    """``g`` (object space) in world space; False when the transform is not a similarity.

    Means go through the full matrix; rotations and SH colour are rotated by the matrix's
    rotation, log-scales offset by the log of its uniform scale (the cube root of its
    determinant when the scale is not uniform, which is then an approximation).
    """
    exact = split_similarity(world_from_object)[2]
    return g.transformed(world_from_object, approximate=True), exact
