"""Pairs chosen by the recovered geometry: images whose views overlap but were never matched.

Pairs from position priors miss oblique views of the same ground taken from far apart.
Once a model exists, each image's own 3D points, projected into every other camera, say
how much of its view that camera sees. Matching the best overlapping unmatched images ties
the model together the way exhaustive matching would, for a few pairs per image.
numpy only, apart from reading the pycolmap Reconstruction.
"""

from __future__ import annotations

import numpy as np

MIN_OVERLAP = 0.3  # fraction of an image's sampled points inside the other view, to propose the pair


def observed_points(rec, names: list[str], samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``samples`` 3D points seen by each image of ``names`` that ``rec`` registered:
    (points ``[P, 3]`` in the model's world frame, owner ``[P]`` index into ``names``)."""
    rng = np.random.default_rng(seed)
    index = {n: k for k, n in enumerate(names)}
    xyz, owner = [], []
    for image_id in sorted(rec.reg_image_ids()):
        im = rec.images[image_id]
        ids = np.array([p.point3D_id for p in im.get_observation_points2D()], np.int64)
        if im.name not in index or len(ids) == 0:
            continue
        if len(ids) > samples:
            ids = rng.choice(ids, samples, replace=False)
        xyz.append(np.array([rec.points3D[int(i)].xyz for i in ids]))
        owner.append(np.full(len(ids), index[im.name]))
    if not xyz:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    return np.concatenate(xyz), np.concatenate(owner)


def view_overlap(points: np.ndarray, owner: np.ndarray, n: int, cameras: dict[int, tuple]) -> np.ndarray:
    """``[n, n]`` overlap: row a, column b is the fraction of image a's points (``points [P, 3]``,
    ``owner [P]``) that project in front of camera b and inside its image.

    ``cameras``: index -> (``cam_from_world [3, 4]``, ``K [3, 3]``, width, height); columns of
    images without a camera stay 0. Distortion is ignored: this only ranks candidate pairs.
    """
    counts = np.bincount(owner, minlength=n).astype(np.float64)
    overlap = np.zeros((n, n))
    for b, (T, K, width, height) in cameras.items():
        X = points @ T[:, :3].T + T[:, 3]  # [P, 3] in camera b
        z = X[:, 2]
        front = z > 1e-9
        uv = (X[:, :2] / np.where(front, z, 1.0)[:, None]) @ K[:2, :2].T + K[:2, 2]
        inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
        overlap[:, b] = np.bincount(owner[inside], minlength=n) / np.maximum(counts, 1.0)
    np.fill_diagonal(overlap, 0.0)
    return overlap


def best_new_pairs(overlap: np.ndarray, tried: np.ndarray, per_image: int,
                   min_overlap: float = MIN_OVERLAP) -> np.ndarray:
    """Each image's ``per_image`` untried partners of highest overlap above ``min_overlap``:
    pairs ``[M, 2]`` (i < j, unique). ``tried [K, 2]``: pairs matched already."""
    score = overlap.copy()
    if len(tried):
        score[tried[:, 0], tried[:, 1]] = 0.0
        score[tried[:, 1], tried[:, 0]] = 0.0
    np.fill_diagonal(score, 0.0)
    k = min(per_image, score.shape[1])
    if k <= 0:
        return np.zeros((0, 2), np.int64)
    top = np.argsort(-score, axis=1, kind="stable")[:, :k]  # [n, k]
    rows = np.repeat(np.arange(len(score)), k)
    cols = top.ravel()
    keep = score[rows, cols] > min_overlap
    pairs = np.sort(np.stack([rows[keep], cols[keep]], axis=1), axis=1)
    return np.unique(pairs, axis=0).reshape(-1, 2)


def model_cameras(rec, names: list[str]) -> dict[int, tuple]:
    """index into ``names`` -> (``cam_from_world [3, 4]``, K, width, height) of ``rec``'s images."""
    index = {n: k for k, n in enumerate(names)}
    out = {}
    for image_id in rec.reg_image_ids():
        im = rec.images[image_id]
        if im.name in index:
            cam = rec.cameras[im.camera_id]
            out[index[im.name]] = (im.cam_from_world().matrix(), cam.calibration_matrix(), cam.width, cam.height)
    return out


def covisible_pairs(rec, names: list[str], tried: np.ndarray, per_image: int, samples: int = 300,
                    seed: int = 0) -> tuple[np.ndarray, dict]:
    """New pairs ``[M, 2]`` (indices into ``names``) whose views ``rec`` says overlap, and stats."""
    points, owner = observed_points(rec, names, samples, seed)
    overlap = view_overlap(points, owner, len(names), model_cameras(rec, names))
    pairs = best_new_pairs(overlap, tried, per_image)
    return pairs, {"proposed": int(len(pairs)), "per_image": per_image, "min_overlap": MIN_OVERLAP}
