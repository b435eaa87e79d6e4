"""The classical registration: FPFH + RANSAC, then ICP (Open3D's global-registration recipe
for a voxel size v: normals at 2 v, FPFH at 5 v, RANSAC distance 1.5 v, ICP down to 0.4 v).

With ``scale`` (fields from separate SfM runs, unknown relative scale), each field's voxel
size is taken relative to its own robust diagonal, the RANSAC hypotheses and ICP are
similarities (point-to-point, Umeyama), and the result carries the scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .field import Field, surface_points
from .fpfh import estimate_normals, fpfh
from .icp import icp
from .ransac import match_features, ransac


@dataclass
class Cloud:
    """Surface points of one field at the coarse (features) and fine (ICP) voxel sizes."""

    voxel: float
    coarse: np.ndarray  # [M, 3]
    normals: np.ndarray  # [M, 3]
    features: np.ndarray  # [M, 33]
    colors: np.ndarray  # [M, 3] view-averaged, in [0, 1]
    fine: np.ndarray  # [F, 3]
    fine_normals: np.ndarray  # [F, 3]


def make_cloud(f: Field, voxel: float, surface_opacity: float) -> Cloud:
    coarse, colors, _ = surface_points(f.gaussians, voxel, surface_opacity)
    fine = surface_points(f.gaussians, 0.5 * voxel, surface_opacity)[0]
    return cloud_from_points(coarse, colors, fine, voxel)


def cloud_from_points(coarse: np.ndarray, colors: np.ndarray, fine: np.ndarray, voxel: float) -> Cloud:
    """Normals at 2 v and FPFH at 5 v of the coarse points; normals at v of the fine ones."""
    normals = estimate_normals(coarse, 2 * voxel, 30)
    return Cloud(voxel, coarse, normals, fpfh(coarse, normals, 5 * voxel, 100), colors, fine,
                 estimate_normals(fine, voxel, 30))


@dataclass
class Estimate:
    target_from_source: np.ndarray  # [4, 4]
    inliers: int  # RANSAC inlier correspondences
    correspondences: int
    fitness: float  # fraction of fine source points within ``fitness_voxels`` v of the target after ICP
    rmse: float  # of the ICP's last matches (within 0.4 v)
    overlap: float  # fraction of coarse source points within 1.5 v of the target
    fitness_voxels: float = 0.4  # the distance fitness is measured at, in target voxels
    photometric_error: float | None = None  # of the pose chosen by photometric.best_turn, when it ran
    turn: int | None = None  # which photometric.best_turn chose: 0 the pose, k its half-turn about axis k
    axial_deg: float | None = None  # best_turn's nominal turn about the target's axis of revolution (ICP adds a little)


COLOR_WEIGHT = 50.0  # colour (0–1 per channel) against FPFH's three histograms of 100 each


def descriptors(c: Cloud) -> np.ndarray:
    """``[M, 36]`` what points are matched by: FPFH and the view-averaged colour."""
    return np.c_[c.features, COLOR_WEIGHT * c.colors]


def register_clouds(src: Cloud, tgt: Cloud, scale: bool, rng: np.random.Generator) -> Estimate:
    """``target_from_source`` of two clouds (v is the target's voxel): FPFH matches, RANSAC, ICP."""
    v = tgt.voxel
    corr = match_features(descriptors(src), descriptors(tgt))
    if len(corr) < 3:
        return Estimate(np.eye(4), 0, len(corr), 0.0, float("inf"), 0.0)
    coarse = ransac(src.coarse, tgt.coarse, corr, 1.5 * v, rng, scale=scale)
    best = pick(coarse.candidates, src, tgt)
    return refine(src, tgt, best, scale, len(coarse.inliers), len(corr))


def agreement(T: np.ndarray, src: Cloud, tgt: Cloud, max_color: float = 0.2, tree=None) -> float:
    """Fraction of the source's coarse points that ``T`` puts within 1.5 v of a target
    point of a similar colour (each channel within ``max_color``): the whole surface,
    colour included, judges a hypothesis — a symmetric shape's flip matches the geometry
    but not the paint. ``tree``: a ``cKDTree`` of ``tgt.coarse``, when the caller has one."""
    from scipy.spatial import cKDTree

    tree = cKDTree(tgt.coarse) if tree is None else tree
    d, j = tree.query(src.coarse @ T[:3, :3].T + T[:3, 3], k=1)
    close = d < 1.5 * tgt.voxel
    same = np.abs(src.colors[close] - tgt.colors[j[close]]).max(1) < max_color
    return float(same.sum()) / max(len(src.coarse), 1)


def principal_flips(points: np.ndarray) -> list[np.ndarray]:
    """``[4, 4]`` half turns of ``points [N, 3]`` about each of their principal axes
    through their centroid: the moves that map a nearly symmetric object (a car's front
    and back, a tent's two sides) onto itself."""
    if len(points) < 3:
        return []
    c = points.mean(0)
    axes = np.linalg.eigh(np.cov((points - c).T))[1]
    flips = []
    for u in axes.T:
        F = np.eye(4)
        F[:3, :3] = 2 * np.outer(u, u) - np.eye(3)
        F[:3, 3] = c - F[:3, :3] @ c
        flips.append(F)
    return flips


def pick(candidates: list[np.ndarray], src: Cloud, tgt: Cloud, refine_best: int = 30, flip_best: int = 5) -> np.ndarray:
    """The candidate with the best ``agreement`` after a short ICP on the coarse points:
    the ``refine_best`` best by agreement are refined first (a near-miss of the true pose
    then beats a wrong pose that happened to score higher unrefined). The ``flip_best``
    best also enter flipped by each ``principal_flips`` of the target: the matches of a
    nearly symmetric object often find only its mirror-image pose, which the colour then
    tells apart (benchmarks.registration's datagen pairs: 67 % → 73 % success)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(tgt.coarse)
    score = lambda T: agreement(T, src, tgt, tree=tree)  # noqa: E731
    scored = sorted(((score(T), k, T) for k, T in enumerate(candidates)), key=lambda x: (-x[0], x[1]))
    flips = principal_flips(tgt.coarse)
    flipped = [F @ T for _, _, T in scored[:flip_best] for F in flips]
    pool = scored[:refine_best] + [(score(T), len(candidates) + k, T) for k, T in enumerate(flipped)]
    ranked = [T for _, _, T in sorted(pool, key=lambda x: (-x[0], x[1]))[:refine_best]]
    refined = [coarse_icp(T, src, tgt, False, [1.5], iterations=10) for T in ranked]
    return max(refined, key=score)


def surface_thickness(points: np.ndarray, k: int = 16) -> tuple[float, float]:
    """The median distance of ``points [N, 3]`` to the plane of their ``k`` nearest
    neighbours (RMS, from the smallest eigenvalue σ₀² of the neighbourhood's covariance),
    and the median flatness σ₀ / σ₁ (small on a surface, near 1 in a cloud that fills a
    volume); ``(0, 0)`` for fewer than ``k`` points."""
    from scipy.spatial import cKDTree

    if len(points) < k:
        return 0.0, 0.0
    nb = points[cKDTree(points).query(points, k=k)[1]]
    q = nb - nb.mean(1, keepdims=True)
    ev = np.maximum(np.linalg.eigvalsh(np.einsum("nki,nkj->nij", q, q) / k), 0)
    return float(np.median(np.sqrt(ev[:, 0]))), float(np.median(np.sqrt(ev[:, 0] / np.maximum(ev[:, 1], 1e-30))))


MAX_FLATNESS = 0.65  # a cloud less flat than this is no surface: its fitness is judged at 0.4 v


def fitness_voxels(src: Cloud, tgt: Cloud) -> float:
    """The distance, in target voxels, at which a registration's fitness is judged: three
    times the thinner of the two surfaces' thickness, within 0.4–1 voxel. A sharp surface
    is judged at 0.4 v (ICP's last distance); a small or short-trained field's surface is
    a third of a voxel thick or more, and two such fields of one object, exactly aligned,
    put only 11–25 % of their points within 0.4 v of each other (datagen pairs at 96 px,
    flatness 0.25–0.58). Clouds that fill a volume (flatness ≥ ``MAX_FLATNESS``; random
    points: 0.74) keep 0.4 v, where chance puts few of them near anything."""
    v = tgt.voxel
    (ts, fs), (tt, ft) = surface_thickness(src.fine * (v / src.voxel)), surface_thickness(tgt.fine)
    if max(fs, ft) >= MAX_FLATNESS:
        return 0.4
    return float(np.clip(3 * min(ts, tt) / v, 0.4, 1.0))


def coarse_icp(target_from_source: np.ndarray, src: Cloud, tgt: Cloud, scale: bool, reaches: list[float],
               iterations: int) -> np.ndarray:
    """``[4, 4]`` ICP on the clouds' coarse points from ``target_from_source``, at each of
    ``reaches`` (target voxels) in turn: point-to-plane, or point-to-point with a similarity."""
    return icp(src.coarse, tgt.coarse, target_from_source, [r * tgt.voxel for r in reaches],
               tgt_normals=None if scale else tgt.normals, scale=scale, iterations=iterations).target_from_source


def refine(src: Cloud, tgt: Cloud, coarse: np.ndarray, scale: bool, inliers: int, correspondences: int) -> Estimate:
    """ICP from a coarse ``target_from_source`` on the fine points, then the scores."""
    v = tgt.voxel
    fine = icp(src.fine, tgt.fine, coarse, [1.5 * v, 0.8 * v, 0.4 * v],
               tgt_normals=None if scale else tgt.fine_normals, scale=scale)
    return scored(src, tgt, fine.target_from_source, inliers, correspondences, fine.rmse)


def scored(src: Cloud, tgt: Cloud, T: np.ndarray, inliers: int, correspondences: int,
           rmse: float | None = None) -> Estimate:
    """``T`` (``target_from_source [4, 4]``) as it is, with its fitness and overlap; ``rmse``
    ICP's, or (None) that of the fine points within 0.4 v."""
    from scipy.spatial import cKDTree

    v = tgt.voxel
    d = cKDTree(tgt.coarse).query(src.coarse @ T[:3, :3].T + T[:3, 3], k=1)[0]
    at = fitness_voxels(src, tgt)
    d_fine = cKDTree(tgt.fine).query(src.fine @ T[:3, :3].T + T[:3, 3], k=1)[0]
    if rmse is None:
        close = d_fine[d_fine < 0.4 * v]
        rmse = float(np.sqrt((close ** 2).mean())) if close.size else float("inf")
    return Estimate(T, inliers, correspondences, float((d_fine < at * v).mean()), rmse,
                    float((d < 1.5 * v).mean()), at)
