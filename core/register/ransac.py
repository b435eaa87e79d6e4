"""RANSAC over feature correspondences (the coarse stage of the classical registration).

Correspondences are nearest neighbours in descriptor space, both ways. Hypotheses are the
Procrustes fits of random correspondence triplets, filtered by the edge-length test (the three source edges and target edges agree to ``edge_ratio``, up
to one common scale when ``scale``), scored by the number of correspondences they map
within ``distance``; batches of hypotheses are evaluated at once (numpy), and sampling stops
when the best inlier ratio makes a better hypothesis improbable (``confidence``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .rigid import apply, batched_kabsch, procrustes


@dataclass
class RansacResult:
    target_from_source: np.ndarray  # [4, 4]
    inliers: np.ndarray  # [I] indices into the correspondences
    correspondences: np.ndarray  # [C, 2] (source index, target index)
    hypotheses: int  # how many were scored
    candidates: list  # the best hypotheses [4, 4], refitted, most inliers first


def match_features(f_src: np.ndarray, f_tgt: np.ndarray) -> np.ndarray:
    """``[C, 2]`` (source, target) index pairs: each source point's nearest target
    descriptor and each target point's nearest source descriptor, each pair once. Not
    only the mutual ones: on fields trained from small photos (benchmarks.registration's
    datagen pairs at 96 px) keeping only mutual matches left RANSAC without the true pose
    on a third more pairs (47 % success against 67 %)."""
    s2t = cKDTree(f_tgt).query(f_src, k=1)[1]
    t2s = cKDTree(f_src).query(f_tgt, k=1)[1]
    pairs = np.r_[np.c_[np.arange(len(f_src)), s2t], np.c_[t2s, np.arange(len(f_tgt))]]
    return np.unique(pairs, axis=0)


def _edges(p: np.ndarray) -> np.ndarray:
    """``[B, 3]`` edge lengths of triangles ``p [B, 3, 3]``."""
    return np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2)


def _edge_ok(ps: np.ndarray, pt: np.ndarray, ratio: float, scale: bool) -> np.ndarray:
    es, et = _edges(ps), _edges(pt)
    if scale:  # one common scale: compare the edge ratios with their mean
        k = et.sum(1, keepdims=True) / np.maximum(es.sum(1, keepdims=True), 1e-12)
        es = es * k
    lo, hi = np.minimum(es, et), np.maximum(es, et)
    return np.all(lo >= ratio * hi, axis=1) & np.all(hi > 0, axis=1)


def ransac(src: np.ndarray, tgt: np.ndarray, corr: np.ndarray, distance: float, rng: np.random.Generator,
           scale: bool = False, max_hypotheses: int = 40_000, batch: int = 2000, confidence: float = 0.999,
           edge_ratio: float = 0.9, keep: int = 100, min_hypotheses: int = 20_000) -> RansacResult:
    """Best ``target_from_source`` for points ``src [N, 3]``, ``tgt [M, 3]`` and
    correspondences ``corr [C, 2]`` (C ≥ 3), and the ``keep`` best hypotheses (each
    refitted to its inliers) for a caller that scores them on more than the matches
    (which is why at least ``min_hypotheses`` are drawn, whatever the confidence says)."""
    ps, pt = src[corr[:, 0]], tgt[corr[:, 1]]
    pool: list[tuple[int, np.ndarray]] = []  # (inlier count, hypothesis), best first
    tried = 0
    while tried < max_hypotheses:
        pick = rng.integers(0, len(corr), size=(batch, 3))
        tri_s, tri_t = ps[pick], pt[pick]
        ok = _edge_ok(tri_s, tri_t, edge_ratio, scale)
        tried += batch
        if not ok.any():
            continue
        T = batched_kabsch(tri_s[ok], tri_t[ok], scale)
        moved = np.einsum("bij,cj->bci", T[:, :3, :3], ps) + T[:, None, :3, 3]
        count = (((moved - pt[None]) ** 2).sum(2) < distance * distance).sum(1)
        top = np.argsort(-count, kind="stable")[:keep]
        pool = sorted(pool + [(int(count[b]), T[b]) for b in top], key=lambda x: -x[0])[:keep]
        if tried >= min_hypotheses and _enough(pool[0][0] / len(corr), tried, confidence):
            break
    fitted = [_refit(T, ps, pt, distance, scale) for _, T in pool] or [(np.eye(4), np.zeros(0, np.int64))]
    fitted.sort(key=lambda x: -len(x[1]))
    best_T, best_in = fitted[0]
    return RansacResult(best_T, best_in, corr, tried, [T for T, _ in fitted])


def _refit(T: np.ndarray, ps: np.ndarray, pt: np.ndarray, distance: float, scale: bool):
    """``T`` least-squares refitted to its inliers (twice, while that keeps as many)."""
    inl = np.flatnonzero(((apply(T, ps) - pt) ** 2).sum(1) < distance * distance)
    for _ in range(2):
        if len(inl) < 3:
            break
        T2 = procrustes(ps[inl], pt[inl], scale=scale)
        inl2 = np.flatnonzero(((apply(T2, ps) - pt) ** 2).sum(1) < distance * distance)
        if len(inl2) < len(inl):
            break
        T, inl = T2, inl2
    return T, inl


def _enough(inlier_ratio: float, tried: int, confidence: float) -> bool:
    """Whether ``tried`` samples of 3 have found an all-inlier triplet with ``confidence``."""
    p = inlier_ratio**3
    if p <= 0:
        return False
    if p >= 1:
        return True
    return tried >= np.log(1 - confidence) / np.log(1 - p)
