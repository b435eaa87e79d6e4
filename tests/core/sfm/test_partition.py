"""View-graph partition: normalized cuts along weak links, bounded sizes, overlaps."""

from __future__ import annotations

import numpy as np

from core.sfm.partition import affinity, expand, partition


def _blocks(sizes, strong=100.0, weak=1.0):
    """A chain of dense blocks joined by one weak edge each: pairs, weights, block labels."""
    pairs, weights, labels, start = [], [], [], 0
    for b, n in enumerate(sizes):
        idx = range(start, start + n)
        pairs += [(i, j) for i in idx for j in idx if i < j]
        weights += [strong] * (n * (n - 1) // 2)
        if start:
            pairs.append((start - 1, start))
            weights.append(weak)
        labels += [b] * n
        start += n
    return np.array(pairs), np.array(weights), np.array(labels)


def test_cuts_follow_weak_links():
    pairs, weights, labels = _blocks([8, 8, 8, 8])
    W = affinity(len(labels), pairs, weights)
    clusters = partition(W, max_size=10)
    assert sorted(len(c) for c in clusters) == [8, 8, 8, 8]
    assert all(len(set(labels[c])) == 1 for c in clusters)


def test_sizes_bounded_and_small_components_left_out():
    pairs, weights, labels = _blocks([30])
    pairs = np.vstack([pairs, [[30, 31]]])
    W = affinity(32, pairs, np.append(weights, 5.0))  # images 30, 31: a separate 2-image component
    clusters = partition(W, max_size=8)
    assert all(len(c) <= 8 for c in clusters)
    assert sorted(np.concatenate(clusters).tolist()) == list(range(30))


def test_expand_adds_strongest_neighbours():
    pairs, weights, labels = _blocks([6, 6])
    W = affinity(12, pairs, weights)
    W[0, 6] = W[6, 0] = W[1, 7] = W[7, 1] = W[2, 8] = W[8, 2] = 50.0
    grown = expand(W, [np.arange(6), np.arange(6, 12)], overlap=0.5, min_extra=3)
    assert set(grown[0]) == set(range(6)) | {6, 7, 8} and set(grown[1]) == set(range(6, 12)) | {0, 1, 2}
    assert [len(g) for g in expand(W, [np.arange(6)], overlap=0.0, min_extra=0)] == [6]
