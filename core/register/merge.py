"""Joining Gaussian fields that are already in one frame."""

from __future__ import annotations

import numpy as np

from ..gaussians import Gaussians


def _with_degree(g: Gaussians, k: int) -> np.ndarray:
    """SH coefficients of ``g`` padded with zeros (or cut) to ``k`` per channel."""
    if g.sh.shape[1] >= k:
        return g.sh[:, :k]
    pad = np.zeros((len(g), k - g.sh.shape[1], 3), g.sh.dtype)
    return np.concatenate([g.sh, pad], axis=1)


def merge(fields: list[Gaussians]) -> Gaussians:
    """One field holding every Gaussian of ``fields``, at the highest SH degree among them
    (lower degrees padded with zero coefficients, which leaves their colour unchanged)."""
    k = max(g.sh.shape[1] for g in fields)
    cat = lambda name: np.concatenate([getattr(g, name) for g in fields])  # noqa: E731
    return Gaussians(cat("means"), cat("quats"), cat("log_scales"), cat("opacity_logits"),
                     np.concatenate([_with_degree(g, k) for g in fields]))
