"""Cleanup selections on a Gaussian field: crop box, opacity, size, distance from cameras.

Each returns a boolean mask ``[N]`` (True = selected) computed on world-space attributes,
so the add-on's object transform is applied first (``Gaussians.transformed``). numpy only:
the add-on calls these inside Blender.
"""

from __future__ import annotations

import numpy as np

from .gaussians import Gaussians


def inside_box(means: np.ndarray, world_from_box: np.ndarray) -> np.ndarray:
    """``[N]`` True where ``means [N, 3]`` (world) lie in the box ``world_from_box [4, 4]``
    maps the cube [-1, 1]³ onto (any affine box: rotated, non-uniformly scaled)."""
    box_from_world = np.linalg.inv(np.asarray(world_from_box, np.float64))
    p = means.astype(np.float64) @ box_from_world[:3, :3].T + box_from_world[:3, 3]
    return np.all(np.abs(p) <= 1.0, axis=1)


def opacity_below(g: Gaussians, threshold: float) -> np.ndarray:
    """``[N]`` True where the opacity is below ``threshold`` (faint haze)."""
    return g.opacities < threshold


def scale_above(g: Gaussians, threshold: float) -> np.ndarray:
    """``[N]`` True where the largest standard deviation exceeds ``threshold`` (world units)."""
    return np.exp(g.log_scales.max(axis=1).astype(np.float64)) > threshold


def nearest_camera_distance(means: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """``[N]`` distance of each mean ``[N, 3]`` to the nearest camera centre ``[C, 3]``
    (brute force in chunks: Blender's Python has numpy, not scipy)."""
    c = np.asarray(centers, np.float64).reshape(-1, 3)
    if len(c) == 0:
        raise ValueError("no cameras")
    out = np.empty(len(means))
    step = max(1, 2 ** 22 // len(c))
    for i in range(0, len(means), step):
        p = means[i:i + step].astype(np.float64)
        d2 = (p * p).sum(1)[:, None] - 2 * p @ c.T + (c * c).sum(1)[None]
        out[i:i + step] = np.sqrt(np.maximum(d2.min(axis=1), 0))
    return out


def camera_distance(g: Gaussians, centers: np.ndarray, threshold: float, farther: bool = True) -> np.ndarray:
    """``[N]`` True where the nearest camera centre is farther than ``threshold`` (background),
    or nearer (``farther=False``: floaters in front of the lenses)."""
    d = nearest_camera_distance(g.means, centers)
    return d > threshold if farther else d < threshold
