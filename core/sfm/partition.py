"""View-graph partition for divide-and-conquer SfM: recursive normalized cuts (spectral
bisection on match weights) into clusters of bounded size, then each cluster grown with
overlapping images from its strongest neighbours. numpy/scipy only; images are indices.
"""

from __future__ import annotations

import math

import numpy as np


def affinity(n: int, pairs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Symmetric match-weight matrix ``[n, n]`` of ``pairs [M, 2]`` with ``weights [M]``."""
    W = np.zeros((n, n))
    W[pairs[:, 0], pairs[:, 1]] = weights
    W[pairs[:, 1], pairs[:, 0]] = weights
    return W


def components(W: np.ndarray, idx: np.ndarray) -> list[np.ndarray]:
    """Connected components of the images ``idx`` in the graph ``W``."""
    from scipy.sparse.csgraph import connected_components

    n, labels = connected_components(W[np.ix_(idx, idx)] > 0, directed=False)
    return [idx[labels == k] for k in range(n)]


def bisect(W: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized-cut bisection of connected images ``idx``: Fiedler vector of the normalized
    Laplacian, split at its median so both halves have (about) the same size."""
    A = W[np.ix_(idx, idx)]
    d = A.sum(axis=1)
    inv_sqrt = 1.0 / np.sqrt(np.maximum(d, 1e-12))
    L = np.eye(len(idx)) - inv_sqrt[:, None] * A * inv_sqrt[None, :]
    _, vecs = np.linalg.eigh(L)
    fiedler = vecs[:, 1] * inv_sqrt  # relaxed indicator of the cut
    order = np.argsort(fiedler, kind="stable")
    half = len(idx) // 2
    return np.sort(idx[order[:half]]), np.sort(idx[order[half:]])


def partition(W: np.ndarray, max_size: int, min_size: int = 3) -> list[np.ndarray]:
    """Clusters (index arrays) of at most ``max_size`` images; components smaller than
    ``min_size`` (too small to reconstruct) are left out."""
    todo = components(W, np.arange(len(W)))
    clusters = []
    while todo:
        idx = todo.pop()
        if len(idx) < min_size:
            continue
        if len(idx) <= max_size:
            clusters.append(idx)
            continue
        for half in bisect(W, idx):
            todo.extend(components(W, half))
    return sorted(clusters, key=lambda c: (-len(c), c[0]))


def expand(W: np.ndarray, clusters: list[np.ndarray], overlap: float, min_extra: int = 4) -> list[np.ndarray]:
    """Each cluster plus ``ceil(overlap x size)`` (at least ``min_extra``: chaining a Sim3
    through an overlap needs four shared cameras) outside images most strongly matched to it."""
    grown = []
    for c in clusters:
        inside = np.zeros(len(W), bool)
        inside[c] = True
        strength = W[:, c].sum(axis=1)
        strength[inside] = 0
        k = min(max(math.ceil(overlap * len(c)), min_extra), int((strength > 0).sum()))
        extra = np.argsort(-strength, kind="stable")[:k]
        grown.append(np.sort(np.concatenate([c, extra])))
    return grown
