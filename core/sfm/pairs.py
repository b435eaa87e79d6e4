"""Which image pairs to match: all of them for small sets; for large ones each image's
nearest neighbours by prior position, its most similar images by appearance (``retrieval``)
and its next images in file order; pairs whose priors put them implausibly far apart are
dropped. numpy only; pairs are index pairs
``[M, 2]`` (i < j) into the list of image names."""

from __future__ import annotations

import numpy as np


def exhaustive_pairs(n: int) -> np.ndarray:
    """Every pair of ``n`` images, ``[n (n - 1) / 2, 2]``."""
    i, j = np.triu_indices(n, k=1)
    return np.stack([i, j], axis=1)


def sequential_pairs(n: int, window: int) -> np.ndarray:
    """Each image with its next ``window`` images, ``[M, 2]``."""
    pairs = [(i, j) for i in range(n) for j in range(i + 1, min(n, i + 1 + window))]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def knn_pairs(positions: np.ndarray, known: np.ndarray, k: int) -> np.ndarray:
    """Each image with a prior (``known [N]`` bool) and its ``k`` nearest by ``positions [N, 3]``."""
    idx = np.flatnonzero(known)
    if len(idx) < 2 or k <= 0:
        return np.zeros((0, 2), np.int64)
    from scipy.spatial import cKDTree

    kk = min(k + 1, len(idx))
    _, nn = cKDTree(positions[idx]).query(positions[idx], k=kk)
    a = np.repeat(idx, kk - 1)
    b = idx[nn[:, 1:].ravel()]
    return np.stack([a, b], axis=1)


def unique_pairs(pairs: np.ndarray) -> np.ndarray:
    """Pairs sorted within (i < j) and deduplicated, self-pairs removed."""
    pairs = np.sort(np.asarray(pairs, np.int64).reshape(-1, 2), axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return np.unique(pairs, axis=0)


def auto_max_distance(positions: np.ndarray, known: np.ndarray, k: int) -> float:
    """Default plausible pair distance: 4 x the median distance to the ``k``-th nearest prior."""
    idx = np.flatnonzero(known)
    if len(idx) <= k:
        return np.inf
    from scipy.spatial import cKDTree

    d, _ = cKDTree(positions[idx]).query(positions[idx], k=k + 1)
    return 4.0 * float(np.median(d[:, -1]))


def plausible(pairs: np.ndarray, positions: np.ndarray, known: np.ndarray, max_distance: float) -> np.ndarray:
    """[M] bool: False where both images have priors farther apart than ``max_distance``."""
    i, j = pairs[:, 0], pairs[:, 1]
    both = known[i] & known[j]
    far = np.linalg.norm(positions[i] - positions[j], axis=1) > max_distance
    return ~(both & far)


def choose_pairs(n: int, positions: np.ndarray | None, exhaustive_max: int, knn: int, window: int,
                 max_distance: float = 0.0, similar: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Pairs ``[M, 2]`` to match among ``n`` images, and statistics of how they were chosen.

    ``positions [n, 3]`` are prior positions (NaN rows: no prior), or None; ``similar [K, 2]``
    candidate pairs by appearance (image retrieval), merged in for large sets.
    """
    known = np.zeros(n, bool) if positions is None else np.isfinite(positions).all(axis=1)
    positions = np.zeros((n, 3)) if positions is None else np.where(known[:, None], positions, 0.0)
    similar = np.zeros((0, 2), np.int64) if similar is None else similar
    if n <= exhaustive_max:
        pairs, strategy = exhaustive_pairs(n), "exhaustive"
    else:
        by_prior = knn_pairs(positions, known, knn)
        pairs = unique_pairs(np.vstack([sequential_pairs(n, window), by_prior, similar]))
        strategy = "+".join(["sequential"] + ["priors-knn"] * bool(len(by_prior)) + ["retrieval"] * bool(len(similar)))
    limit = max_distance if max_distance > 0 else auto_max_distance(positions, known, knn)
    keep = plausible(pairs, positions, known, limit) if known.any() else np.ones(len(pairs), bool)
    stats = {"candidates": int(len(pairs)), "rejected_by_priors": int((~keep).sum()),
             "max_pair_distance": None if not np.isfinite(limit) else float(limit),
             "strategy": strategy, "exhaustive_count": n * (n - 1) // 2}
    return pairs[keep], stats
