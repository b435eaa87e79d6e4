"""Did the reconstruction cover the photos? Which were left out and why, from the verified
view graph: a photo with no verified pair overlaps nothing that was matched; one with pairs
that still did not register had pairs too weak to place it; photos in separate connected
groups of the graph cannot share one model."""

from __future__ import annotations

import numpy as np

from .matching import ViewGraph

WARN_SHARE = 0.9  # fewer photos registered than this share: a warning
MIN_GROUP = 3  # a group of the view graph this large could have made a model of its own


def coverage(graph: ViewGraph, names: list[str], registered: set[str]) -> dict:
    """For report.json: counts, the unregistered photos split by cause, and the sizes of the
    view graph's connected groups (largest first, groups of ``MIN_GROUP`` photos or more)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    index = {n: k for k, n in enumerate(graph.names)}
    n = len(graph.names)
    degree = np.bincount(graph.pairs.ravel(), minlength=n) if n else np.zeros(0, np.int64)
    adjacency = coo_matrix((np.ones(len(graph.pairs)), (graph.pairs[:, 0], graph.pairs[:, 1])), shape=(n, n))
    _, label = connected_components(adjacency, directed=False)
    sizes = sorted(np.bincount(label).tolist(), reverse=True) if n else []
    missing = [m for m in names if m not in registered]
    no_pair = [m for m in missing if m not in index or degree[index[m]] == 0]
    return {"photos": len(names), "registered": len(names) - len(missing), "no_verified_pair": no_pair,
            "weak_pairs": [m for m in missing if m not in no_pair],
            "groups": [s for s in sizes if s >= MIN_GROUP]}


def coverage_warnings(cov: dict) -> list[str]:
    """Lines for the user when a large share of the photos is left out, or the photos fall
    into several unconnected groups; empty when the run covered them."""
    lines = []
    n, r = cov["photos"], cov["registered"]
    if n and r < WARN_SHARE * n:
        why = []
        if cov["no_verified_pair"]:
            why.append(f"{_count(cov['no_verified_pair'])} no verified pair (no overlap found with any photo "
                       "matched: more pairs, --retrieval higher, or photos that overlap)")
        if cov["weak_pairs"]:
            why.append(f"{_count(cov['weak_pairs'])} pairs too weak to place them (few verified matches)")
        lines.append(f"only {r}/{n} photos registered: " + "; ".join(why) + " (report.json lists them)")
    if len(cov["groups"]) > 1:
        lines.append(f"the photos form {len(cov['groups'])} groups with no verified pair between them "
                     f"(sizes {', '.join(map(str, cov['groups']))}): one model cannot hold them all")
    return lines


def _count(names: list[str]) -> str:
    return f"{len(names)} {'has' if len(names) == 1 else 'have'}"
