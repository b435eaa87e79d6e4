"""Iterative closest point: point-to-plane (rigid, Gauss–Newton on the linearised rotation)
and point-to-point (Umeyama, for a similarity), over shrinking correspondence distances."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .rigid import apply, make_transform, procrustes, rotation_from_vector


@dataclass
class IcpResult:
    target_from_source: np.ndarray  # [4, 4]
    fitness: float  # fraction of source points with a target point within the last distance
    rmse: float  # RMS distance of those matches
    iterations: int


def _plane_step(p: np.ndarray, q: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``[4, 4]`` increment minimising Σ ((R p + t − q)·n)² with R ≈ I + [ω]×."""
    A = np.c_[np.cross(p, n), n]  # [K, 6]
    b = ((q - p) * n).sum(1)
    x = np.linalg.lstsq(A.T @ A + 1e-9 * np.eye(6), A.T @ b, rcond=None)[0]
    return make_transform(rotation_from_vector(x[:3]), x[3:])


def icp(src: np.ndarray, tgt: np.ndarray, init: np.ndarray, distances: list[float],
        tgt_normals: np.ndarray | None = None, scale: bool = False, iterations: int = 30,
        tol: float = 1e-7) -> IcpResult:
    """Refine ``init`` (``target_from_source [4, 4]``) aligning ``src [N, 3]`` to ``tgt [M, 3]``:
    point-to-plane with ``tgt_normals [M, 3]`` unless ``scale`` (then point-to-point with a
    similarity), ``iterations`` at each correspondence distance of ``distances`` in turn."""
    tree = cKDTree(tgt)
    T, total = np.asarray(init, np.float64).copy(), 0
    for dist in distances:
        for _ in range(iterations):
            total += 1
            moved = apply(T, src)
            d, j = tree.query(moved, k=1, distance_upper_bound=dist)
            keep = np.isfinite(d)
            if keep.sum() < 6:
                break
            if scale or tgt_normals is None:
                step = procrustes(moved[keep], tgt[j[keep]], scale=scale)
            else:
                step = _plane_step(moved[keep], tgt[j[keep]], tgt_normals[j[keep]])
            T = step @ T
            if np.abs(step - np.eye(4)).max() < tol:
                break
    d, _ = tree.query(apply(T, src), k=1, distance_upper_bound=distances[-1])
    keep = np.isfinite(d)
    rmse = float(np.sqrt((d[keep] ** 2).mean())) if keep.any() else float("inf")
    return IcpResult(T, float(keep.mean()), rmse, total)
