"""Weighted Procrustes and the errors of an estimated transform.

``procrustes(src, dst)`` solves ``min Σ w_i ‖s R src_i + t - dst_i‖²`` in closed form
(``core.sfm.align.umeyama`` as a matrix); ``batched_kabsch`` does the same for a batch of
tiny point sets (RANSAC's hypotheses).
"""

from __future__ import annotations

import math

import numpy as np


def make_transform(R: np.ndarray, t: np.ndarray, s: float = 1.0) -> np.ndarray:
    """``[4, 4]`` similarity ``x ↦ s R x + t``."""
    T = np.eye(4)
    T[:3, :3] = s * np.asarray(R, dtype=np.float64)
    T[:3, 3] = t
    return T


def rotation_from_vector(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: ``[3, 3]`` rotation of the rotation vector ``omega [3]`` (axis × radians)."""
    a = float(np.linalg.norm(omega))
    K = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    if a < 1e-12:
        return np.eye(3) + K
    K /= a
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points [N, 3]`` mapped by ``T [4, 4]``."""
    return points @ T[:3, :3].T + T[:3, 3]


def procrustes(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None,
               scale: bool = False) -> np.ndarray:
    """``dst_from_src [4, 4]`` minimising the weighted squared distances of matched points
    ``src [N, 3]`` → ``dst [N, 3]`` (N ≥ 3, not collinear); a similarity when ``scale``.
    The matrix of ``core.sfm.align.umeyama``, the project's one closed-form fit."""
    from ..sfm.align import umeyama

    return umeyama(src, dst, with_scale=scale, weights=weights).matrix()


def batched_kabsch(src: np.ndarray, dst: np.ndarray, scale: bool = False) -> np.ndarray:
    """``[B, 4, 4]`` Procrustes of each of B point sets ``src, dst [B, M, 3]`` (equal weights)."""
    mu_s, mu_d = src.mean(1, keepdims=True), dst.mean(1, keepdims=True)
    a, b = src - mu_s, dst - mu_d
    H = np.einsum("bmi,bmj->bij", a, b)
    U, S, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, 1, 2)))
    d[d == 0] = 1.0
    D = np.zeros_like(H)
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = V @ D @ np.swapaxes(U, 1, 2)
    s = np.ones(len(src))
    if scale:
        s = (S * np.diagonal(D, axis1=1, axis2=2)).sum(1) / np.maximum((a * a).sum((1, 2)), 1e-300)
    T = np.zeros((len(src), 4, 4))
    T[:, :3, :3] = s[:, None, None] * R
    T[:, :3, 3] = mu_d[:, 0] - np.einsum("bij,bj->bi", T[:, :3, :3], mu_s[:, 0])
    T[:, 3, 3] = 1.0
    return T


def scale_of(T: np.ndarray) -> float:
    """The uniform scale of a similarity ``T [4, 4]``."""
    return float(np.cbrt(abs(np.linalg.det(T[:3, :3]))))


def rotation_error_deg(T_est: np.ndarray, T_true: np.ndarray) -> float:
    """Geodesic angle (degrees) between the rotations of two similarities."""
    Ra, Rb = T_est[:3, :3] / scale_of(T_est), T_true[:3, :3] / scale_of(T_true)
    c = (np.trace(Ra.T @ Rb) - 1) / 2
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def translation_error(T_est: np.ndarray, T_true: np.ndarray, points: np.ndarray | None = None) -> float:
    """Distance between the translations; with ``points [N, 3]`` (source frame), the RMS
    distance between the points moved by either transform (scale and rotation included)."""
    if points is None:
        return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    d = apply(T_est, points) - apply(T_true, points)
    return float(np.sqrt((d * d).sum(1).mean()))
