"""Pair selection: exhaustive for small sets; prior neighbours plus sequence for large ones;
pairs whose priors are implausibly far apart are dropped."""

from __future__ import annotations

import numpy as np

from core.sfm.pairs import choose_pairs, exhaustive_pairs, sequential_pairs


def _as_set(pairs) -> set[tuple[int, int]]:
    return {tuple(map(int, p)) for p in pairs}


def test_small_sets_are_exhaustive():
    pairs, stats = choose_pairs(6, None, exhaustive_max=10, knn=2, window=1)
    assert _as_set(pairs) == _as_set(exhaustive_pairs(6)) and len(pairs) == 15
    assert stats["strategy"] == "exhaustive" and stats["rejected_by_priors"] == 0


def test_large_sets_use_prior_neighbours_and_sequence():
    n = 100
    x = np.arange(n, dtype=float)
    rng = np.random.default_rng(0)
    positions = np.stack([x, np.zeros(n), np.zeros(n)], axis=1)[rng.permutation(n)]  # file order shuffled
    pairs, stats = choose_pairs(n, positions, exhaustive_max=10, knn=2, window=1)
    got = _as_set(pairs)
    limit = stats["max_pair_distance"]  # automatic: a few times the typical neighbour distance
    assert 2 <= limit <= 20
    far = {p for p in _as_set(sequential_pairs(n, 1)) if abs(positions[p[0], 0] - positions[p[1], 0]) > limit}
    assert far and _as_set(sequential_pairs(n, 1)) - got == far
    order = np.argsort(positions[:, 0])  # spatial neighbours are paired whatever the file order
    for a, b in zip(order[:-1], order[1:]):
        assert tuple(sorted((int(a), int(b)))) in got
    assert stats["strategy"] == "sequential+priors-knn" and stats["rejected_by_priors"] > 0
    assert len(pairs) < n * 4


def test_explicit_distance_limit_and_missing_priors():
    positions = np.array([[0, 0, 0], [1, 0, 0], [50, 0, 0], [np.nan] * 3], dtype=float)
    pairs, stats = choose_pairs(4, positions, exhaustive_max=10, knn=1, window=1, max_distance=5.0)
    assert _as_set(pairs) == {(0, 1), (0, 3), (1, 3), (2, 3)}  # no prior: cannot be judged, kept
    assert stats["rejected_by_priors"] == 2 and stats["max_pair_distance"] == 5.0
