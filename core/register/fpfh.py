"""Voxel down-sampling, normals and Fast Point Feature Histograms (FPFH).

FPFH (Rusu, Blodow, Beetz, ICRA 2009): for a point p with normal n_p and a neighbour q
(d = q - p, |d| = r), the Darboux frame u = n_p, v = u × d/r, w = u × v gives three
angles α = v·n_q, φ = u·d/r, θ = atan2(w·n_q, u·n_q); the point whose normal makes the
smaller angle with the line is taken as p. A point's SPFH is the histogram (11 bins per
angle, 33 in all) over its neighbours within the radius; its FPFH is
SPFH(p) + 1/k Σ_q SPFH(q) / r_pq. Everything is vectorised over the neighbour pairs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

BINS = 11


def voxel_downsample(points: np.ndarray, voxel: float, *attrs: np.ndarray) -> tuple[np.ndarray, ...]:
    """Centroids ``[M, 3]`` of ``points [N, 3]`` per occupied voxel of edge ``voxel``, and the
    mean of each extra per-point array ``attrs [N, ...]`` per voxel."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = []
    for a in (points,) + attrs:
        a = np.asarray(a, np.float64)
        s = np.zeros((len(counts),) + a.shape[1:])
        np.add.at(s, inverse, a)
        out.append(s / counts.reshape((-1,) + (1,) * (a.ndim - 1)))
    return tuple(out)


def neighbour_pairs(points: np.ndarray, radius: float, max_nn: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i, j)`` (i ≠ j) of each point and its up to ``max_nn`` nearest
    neighbours within ``radius``."""
    tree = cKDTree(points)
    k = min(max_nn + 1, len(points))
    dist, idx = tree.query(points, k=k, distance_upper_bound=radius)
    dist, idx = dist.reshape(len(points), k), idx.reshape(len(points), k)
    i = np.repeat(np.arange(len(points)), k).reshape(len(points), k)
    keep = (idx < len(points)) & (idx != i)
    return i[keep], idx[keep]


def estimate_normals(points: np.ndarray, radius: float, max_nn: int = 30,
                     toward: np.ndarray | None = None) -> np.ndarray:
    """Unit normals ``[N, 3]``: the least-variance axis of each point's neighbourhood
    (itself included); oriented toward ``toward`` (a point [3], or one per point [N, 3],
    e.g. the camera that sees it) when given, else outward from the centroid. FPFH's angles
    depend on the signs, so both fields must follow the same rule."""
    i, j = neighbour_pairs(points, radius, max_nn)
    n = len(points)
    count = np.bincount(i, minlength=n).astype(np.float64) + 1
    mean = points.copy()
    np.add.at(mean, i, points[j])
    mean /= count[:, None]
    d_self = points - mean
    cov = np.einsum("ni,nj->nij", d_self, d_self)
    d = points[j] - mean[i]
    np.add.at(cov, i, np.einsum("ni,nj->nij", d, d))
    _, vecs = np.linalg.eigh(cov / count[:, None, None])
    normals = vecs[:, :, 0]
    ref = (points.mean(0) if toward is None else np.asarray(toward)) - points
    flip = (normals * ref).sum(1) < 0 if toward is not None else (normals * ref).sum(1) > 0
    normals[flip] *= -1
    return normals


def _pair_features(points, normals, i, j):
    """``[P, 3]`` (α, φ, θ) of each pair, with the source chosen as Rusu et al. do."""
    d = points[j] - points[i]
    r = np.linalg.norm(d, axis=1)
    d = d / np.maximum(r, 1e-12)[:, None]
    ni, nj = normals[i], normals[j]
    # the smaller angle with the line first; a tie (a sphere's symmetric pairs) keeps the order,
    # so that rounding cannot decide it differently in another frame
    swap = np.abs((ni * d).sum(1)) + 1e-9 < np.abs((nj * d).sum(1))
    ps, pt = np.where(swap[:, None], nj, ni), np.where(swap[:, None], ni, nj)
    d = np.where(swap[:, None], -d, d)
    u = ps
    v = np.cross(u, d)
    v /= np.maximum(np.linalg.norm(v, axis=1), 1e-12)[:, None]
    w = np.cross(u, v)
    alpha = (v * pt).sum(1)
    phi = (u * d).sum(1)
    wy, ux = (w * pt).sum(1), (u * pt).sum(1)
    flat = (np.abs(wy) < 1e-9) & (np.abs(ux) < 1e-9)  # n_t ∥ v: θ undefined, call it 0
    theta = np.where(flat, 0.0, np.arctan2(wy, ux))
    return np.stack([alpha, phi, theta / np.pi], axis=1), r  # each in [-1, 1]


def fpfh(points: np.ndarray, normals: np.ndarray, radius: float, max_nn: int = 100) -> np.ndarray:
    """``[N, 33]`` FPFH descriptors of ``points [N, 3]`` with ``normals [N, 3]``; each of the
    three 11-bin histograms sums to 100 (points without neighbours: zeros)."""
    n = len(points)
    i, j = neighbour_pairs(points, radius, max_nn)
    feats, r = _pair_features(points, normals, i, j)
    bins = np.clip(((feats + 1) * 0.5 * BINS).astype(np.int64), 0, BINS - 1)
    spfh = np.zeros((n, 3 * BINS))
    for a in range(3):
        np.add.at(spfh, (i, a * BINS + bins[:, a]), 1.0)
    count = np.bincount(i, minlength=n).astype(np.float64)
    spfh *= (100.0 / np.maximum(count, 1))[:, None]
    out = np.zeros_like(spfh)
    np.add.at(out, i, spfh[j] / np.maximum(r, 1e-12)[:, None])
    out = spfh + out / np.maximum(count, 1)[:, None]
    for a in range(3):  # renormalise each histogram to 100
        block = out[:, a * BINS:(a + 1) * BINS]
        block *= 100.0 / np.maximum(block.sum(1, keepdims=True), 1e-12)
    return out
