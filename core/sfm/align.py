"""Similarity transforms between camera sets, and the adaptive RANSAC aligner (AdaSfM step 5).

numpy only, independent of pycolmap. A ``Sim3`` maps source points to target points,
``p_target = scale * R @ p_source + t``; functions name it ``target_from_source``.

The aligner's inlier threshold adapts to the data's own scale: it starts from a given
threshold, then repeatedly sets it to ``k`` times a robust scale (1.4826 x median) of
the current inliers' residuals, growing it when too few points agree, until it is
stable. A cluster reconstructed in arbitrary units (0.01 or 100 times the target's)
is therefore aligned as well as one in the target's units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAD_TO_SIGMA = 1.4826  # robust standard deviation from the median absolute residual


@dataclass
class Sim3:
    """``p_target = scale * rotation @ p_source + translation``."""

    scale: float
    rotation: np.ndarray  # [3, 3]
    translation: np.ndarray  # [3]

    def matrix(self) -> np.ndarray:
        """[4, 4] homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3] = self.scale * self.rotation
        T[:3, 3] = self.translation
        return T

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points ``[N, 3]``."""
        return self.scale * points @ self.rotation.T + self.translation

    def inverse(self) -> "Sim3":
        R = self.rotation.T
        return Sim3(1.0 / self.scale, R, -(R @ self.translation) / self.scale)



def _check_points(source: np.ndarray, target: np.ndarray) -> None:
    if source.ndim != 2 or source.shape[1] != 3 or source.shape != target.shape:
        raise ValueError(f"{source.shape=}, {target.shape=}, expected both (N, 3)")


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = True,
            weights: np.ndarray | None = None) -> Sim3:
    """Least-squares ``target_from_source`` for points ``[N, 3]`` (N >= 3; Umeyama 1991),
    each pair weighted by ``weights [N]`` when given."""
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    _check_points(source, target)
    w = np.full(len(source), 1.0 / len(source)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    mu_s, mu_t = w @ source, w @ target
    xs, xt = source - mu_s, target - mu_t
    cov = (xt * w[:, None]).T @ xs
    U, d, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var_s = float(w @ (xs**2).sum(1))
    scale = float(np.trace(np.diag(d) @ S) / var_s) if with_scale and var_s > 0 else 1.0
    return Sim3(scale, R, mu_t - scale * R @ mu_s)


def mean_rotation(rotations: np.ndarray) -> np.ndarray:
    """Chordal L2 mean ``[3, 3]`` of rotations ``[N, 3, 3]``: the rotation nearest their sum."""
    U, _, Vt = np.linalg.svd(rotations.sum(axis=0))
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def similarity_from_rotations(source: np.ndarray, target: np.ndarray, rot_s: np.ndarray,
                              rot_t: np.ndarray) -> Sim3:
    """``target_from_source`` for cameras known in both frames: the rotation is the mean of
    ``rot_t[i] @ rot_s[i].T`` (``world_from_cam [N, 3, 3]`` in each frame), scale and
    translation the least-squares fit of the centres ``[N, 3]`` under it (N >= 2). Unlike
    ``umeyama`` it stays determined when the centres lie on a line (a drive down a street),
    where a fit of the centres alone leaves the roll about that line free."""
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    R = mean_rotation(np.asarray(rot_t) @ np.swapaxes(np.asarray(rot_s), 1, 2))
    mu_s, mu_t = source.mean(0), target.mean(0)
    xs, xt = (source - mu_s) @ R.T, target - mu_t
    var = float((xs**2).sum())
    scale = float((xs * xt).sum() / var) if var > 0 else 1.0
    if scale <= 0:  # centres that disagree completely: no similarity maps one onto the other
        scale = 1.0
    return Sim3(scale, R, mu_t - scale * R @ mu_s)


def rotation_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (radians) between rotations ``a, b [N, 3, 3]``."""
    cos = (np.einsum("nij,nij->n", a, b) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


@dataclass
class AlignConfig:
    """Adaptive Sim3 RANSAC settings."""

    threshold: float = 1.0  # initial inlier distance, target units
    adaptive: bool = True  # re-estimate the threshold from the inlier residuals
    k: float = 3.0  # threshold = k x robust sigma of the inlier residuals
    iterations: int = 300  # RANSAC hypotheses per round
    rounds: int = 10  # threshold re-estimations at most
    min_inliers: int = 3  # fewer agreeing cameras: no alignment
    min_inlier_ratio: float = 0.3  # below this the threshold is treated as too tight
    max_rotation_deg: float = 10.0  # with rotations: an inlier's rotation must agree this well
    seed: int = 0


@dataclass
class AlignResult:
    """An alignment ``target_from_source`` with its inliers and final threshold."""

    target_from_source: Sim3
    inliers: np.ndarray  # [N] bool
    threshold: float  # final inlier distance, target units
    residuals: np.ndarray  # [N] distances after alignment, target units
    rounds: int


def _residuals(sim: Sim3, source, target, rot_s, rot_t, max_angle) -> np.ndarray:
    """Centre distances [N]; infinite where rotations (if given) disagree by more than ``max_angle``."""
    r = np.linalg.norm(sim.apply(source) - target, axis=1)
    if rot_s is not None:
        angles = rotation_angles(sim.rotation @ rot_s, rot_t)
        r = np.where(angles <= max_angle, r, np.inf)
    return r


def ransac_sim3(source, target, threshold: float, cfg: AlignConfig, rng: np.random.Generator,
                rot_s=None, rot_t=None) -> tuple[Sim3, np.ndarray]:
    """MSAC with a fixed ``threshold``: best ``target_from_source`` and its inliers [N] bool.
    With rotations, hypotheses and the refit use them (``similarity_from_rotations``, two
    cameras a sample); without, the centres alone (``umeyama``, three)."""
    n = len(source)
    max_angle = np.deg2rad(cfg.max_rotation_deg)

    def fit(idx):
        if rot_s is None:
            return umeyama(source[idx], target[idx])
        return similarity_from_rotations(source[idx], target[idx], rot_s[idx], rot_t[idx])

    best, best_cost = None, np.inf
    for _ in range(cfg.iterations):
        sim = fit(rng.choice(n, 2 if rot_s is not None else 3, replace=False))
        r = _residuals(sim, source, target, rot_s, rot_t, max_angle)
        cost = np.minimum(r, threshold).__pow__(2).sum()
        if cost < best_cost:
            best, best_cost = sim, cost
    inliers = _residuals(best, source, target, rot_s, rot_t, max_angle) < threshold
    if inliers.sum() >= 3:  # refit on all inliers, then take the inliers of the refit
        best = fit(np.flatnonzero(inliers))
        inliers = _residuals(best, source, target, rot_s, rot_t, max_angle) < threshold
    return best, inliers


def align_sim3(source: np.ndarray, target: np.ndarray, cfg: AlignConfig = AlignConfig(),
               source_rotations: np.ndarray | None = None,
               target_rotations: np.ndarray | None = None) -> AlignResult | None:
    """``target_from_source`` from camera centres ``[N, 3]`` (and ``world_from_cam`` rotations
    ``[N, 3, 3]``), robust to outlier cameras; None when fewer than ``min_inliers`` agree."""
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    _check_points(source, target)
    if len(source) < max(3, cfg.min_inliers):
        return None
    rng = np.random.default_rng(cfg.seed)
    threshold = cfg.threshold
    for round_ in range(1, cfg.rounds + 1):
        sim, inliers = ransac_sim3(source, target, threshold, cfg, rng, source_rotations, target_rotations)
        if not cfg.adaptive:
            break
        new = _next_threshold(sim, inliers, source, target, threshold, cfg)
        if abs(new - threshold) <= 0.05 * threshold:
            break
        threshold = new
    r = _residuals(sim, source, target, source_rotations, target_rotations, np.deg2rad(cfg.max_rotation_deg))
    if inliers.sum() < cfg.min_inliers:
        return None
    return AlignResult(sim, inliers, threshold, r, round_)


MEDIAN_NORM_TO_SIGMA = 1.538  # median length of a 3D standard normal vector (chi, 3 degrees of freedom)
LOOSE_ROLL_DEG = 5.0  # an alignment whose roll_uncertainty_deg exceeds this does not fix its rotation


def roll_uncertainty_deg(target: np.ndarray, result: "AlignResult") -> float:
    """How loosely the centres ``target [N, 3]`` of an alignment (its inliers among them) fix
    its rotation about their principal axis, degrees: about atan(sigma / sqrt(s2^2 + s3^2)), with sigma the
    per-axis noise of the inlier residuals (their median length / 1.538) and s2, s3 the
    second and third singular values of the centred centres (their lever arm about that
    axis, summed in quadrature over the cameras). Collinear centres (one street) give 90."""
    inliers = np.asarray(target)[result.inliers]
    s = np.linalg.svd(inliers - inliers.mean(0), compute_uv=False)
    sigma = float(np.median(result.residuals[result.inliers])) / MEDIAN_NORM_TO_SIGMA
    return float(np.degrees(np.arctan2(sigma, np.hypot(s[1], s[2]))))


def _next_threshold(sim: Sim3, inliers, source, target, threshold: float, cfg: AlignConfig) -> float:
    """k x robust sigma of the inlier residuals; 4 x larger (up to the target's own extent)
    when too few points are inliers."""
    if inliers.sum() < max(cfg.min_inliers, 3, math.ceil(cfg.min_inlier_ratio * len(source))):
        extent = float(np.linalg.norm(target - np.median(target, axis=0), axis=1).max())
        return max(min(4.0 * threshold, extent), threshold)
    r = np.linalg.norm(sim.apply(source[inliers]) - target[inliers], axis=1)
    sigma = MAD_TO_SIGMA * float(np.median(r))
    floor = 1e-9 * max(float(np.abs(target).max()), 1e-300)
    return max(cfg.k * sigma, floor)
