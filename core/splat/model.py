"""Trainable Gaussians: a dict of leaf tensors, and their initialisation.

Parameters (as the reference optimises them): ``means [N, 3]``, ``quats [N, 4]`` (wxyz),
``log_scales [N, 3]``, ``opacity_logits [N]``, ``sh0 [N, 1, 3]`` (DC) and
``shN [N, K - 1, 3]`` (higher degrees, a lower learning rate).
"""

from __future__ import annotations

import numpy as np
import torch

from ..gaussians import SH_C0, Gaussians

PARAM_NAMES = ("means", "quats", "log_scales", "opacity_logits", "sh0", "shN")


def params_from_gaussians(g: Gaussians, sh_degree: int) -> dict[str, torch.nn.Parameter]:
    """Trainable tensors (float32) from ``g``, SH padded or cut to ``sh_degree``."""
    k = (sh_degree + 1) ** 2
    sh = np.zeros((len(g), k, 3), np.float32)
    kk = min(k, g.sh.shape[1])
    sh[:, :kk] = g.sh[:, :kk]
    arrays = dict(means=g.means, quats=g.quats, log_scales=g.log_scales, opacity_logits=g.opacity_logits,
                  sh0=sh[:, :1], shN=sh[:, 1:])
    return {n: torch.nn.Parameter(torch.tensor(np.ascontiguousarray(a), dtype=torch.float32)) for n, a in arrays.items()}


def gaussians_from_params(params: dict[str, torch.Tensor]) -> Gaussians:
    p = {n: t.detach().cpu().numpy() for n, t in params.items()}
    return Gaussians(p["means"], p["quats"], p["log_scales"], p["opacity_logits"],
                     np.concatenate([p["sh0"], p["shN"]], axis=1))


def sh_content_degree(sh: np.ndarray) -> int:
    """The highest SH band holding a nonzero coefficient in ``sh [N, K, 3]`` (0 for DC
    only): what a field trained before already uses, padded coefficients not counted."""
    for degree in range(int(round(np.sqrt(sh.shape[1]))) - 1, 0, -1):
        if np.any(sh[:, degree ** 2:(degree + 1) ** 2]):
            return degree
    return 0


def sh_of(params) -> torch.Tensor:
    """``[N, K, 3]`` SH coefficients."""
    return torch.cat([params["sh0"], params["shN"]], dim=1)


def nearest_distance(points: np.ndarray, k: int = 3) -> np.ndarray:
    """Mean distance of each point to its ``k`` nearest neighbours, ``[P]``."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(points, k=min(k + 1, len(points)))
    d = d[:, 1:] if d.ndim == 2 and d.shape[1] > 1 else np.ones((len(points), 1))
    return np.maximum(d.mean(axis=1), 1e-7)


def init_from_points(points: np.ndarray, colors: np.ndarray, opacity: float = 0.1) -> Gaussians:
    """The reference initialisation: isotropic, scale = mean 3-NN distance, colour → DC."""
    n = len(points)
    scale = nearest_distance(points.astype(np.float64))
    sh = np.zeros((n, 1, 3), np.float32)
    sh[:, 0] = (colors.astype(np.float32) / 255.0 - 0.5) / SH_C0
    return Gaussians(
        means=points.astype(np.float32),
        quats=np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)),
        log_scales=np.repeat(np.log(scale)[:, None], 3, axis=1).astype(np.float32),
        opacity_logits=np.full(n, np.log(opacity / (1 - opacity)), np.float32),
        sh=sh,
    )


def random_points_in_view(cameras, n: int, seed: int = 0, near: float = 0.05, far_frac: float = 1.0):
    """``n`` random points seen by most cameras: sampled in the box of the cameras' common
    view volume (around the point closest to all optical axes), kept if ≥ half the cameras
    see them. Returns ``points [n, 3]``, ``colors [n, 3]`` uint8."""
    rng = np.random.default_rng(seed)
    centers = np.array([c.center for c in cameras])
    dirs = np.array([c.world_from_cam[:3, 2] for c in cameras])
    focus = _closest_point_to_lines(centers, dirs)
    radius = far_frac * np.median(np.linalg.norm(centers - focus, axis=1))
    kept = np.zeros((0, 3))
    while len(kept) < n:
        cand = focus + rng.uniform(-radius, radius, (4 * n, 3))
        seen = np.zeros(len(cand), int)
        for c in cameras:
            uv, z = c.project(cand)
            seen += (z > near) & (uv[:, 0] >= 0) & (uv[:, 0] < c.width) & (uv[:, 1] >= 0) & (uv[:, 1] < c.height)
        kept = np.concatenate([kept, cand[seen >= max(1, len(cameras) // 2)]])
        radius *= 0.8 if len(kept) == 0 else 1.0
    return kept[:n], rng.integers(0, 256, (n, 3), dtype=np.uint8)


def _closest_point_to_lines(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Least-squares point nearest to the lines ``origins + t·dirs``."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for o, d in zip(origins, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ o
    return np.linalg.lstsq(A, b, rcond=None)[0]
