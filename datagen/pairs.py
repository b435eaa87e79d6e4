"""Registration pairs: a view set split into two blocks, each block in its own perturbed frame.

Each block ``b`` gets a random rigid ``target_from_source`` (the source is the block's
perturbed frame, the target the original world): a point ``p_block`` of the block's
frame is ``p_world = target_from_source @ p_block``. Cameras of the block are therefore
``cam_from_block = cam_from_world @ target_from_source``, and a registration method
that recovers ``target_from_source`` puts the block back in the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.cameras import rigid_inverse

MEANING = ("target_from_source maps points of the block's perturbed frame (source) to the original "
           "world (target): p_world = T @ p_block; cam_from_block = cam_from_world @ T")


def kmeans(points: np.ndarray, k: int, rng: np.random.Generator, iterations: int = 50) -> np.ndarray:
    """Labels ``[N]`` in ``0..k-1`` of Lloyd's k-means on ``points [N, D]`` (k-means++ start)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or len(points) < k:
        raise ValueError(f"{points.shape=}, expected (N >= {k}, D)")
    centres = [points[rng.integers(len(points))]]
    for _ in range(1, k):
        d2 = np.min([((points - c) ** 2).sum(1) for c in centres], axis=0)
        centres.append(points[rng.choice(len(points), p=d2 / d2.sum())] if d2.sum() > 0 else points[0])
    centres = np.array(centres)
    labels = np.zeros(len(points), dtype=np.int64)
    for _ in range(iterations):
        labels = ((points[:, None] - centres[None]) ** 2).sum(-1).argmin(1)
        new = np.array([points[labels == j].mean(0) if np.any(labels == j) else centres[j] for j in range(k)])
        if np.allclose(new, centres):
            break
        centres = new
    return labels


def random_rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """A random rotation ``[3, 3]``: uniform over SO(3) when ``max_angle >= pi``, else a uniform
    axis turned by an angle uniform in ``[0, max_angle]`` (radians)."""
    if max_angle >= math.pi:
        q = rng.normal(size=4)
        w, x, y, z = q / np.linalg.norm(q)
    else:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        half = 0.5 * rng.uniform(0.0, max_angle)
        w, (x, y, z) = math.cos(half), math.sin(half) * axis
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def random_rigid(rng: np.random.Generator, max_angle: float, max_translation: float) -> np.ndarray:
    """A random rigid transform ``[4, 4]``; its translation has a uniform direction and a length
    up to ``max_translation``."""
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng, max_angle)
    direction = rng.normal(size=3)
    T[:3, 3] = direction / np.linalg.norm(direction) * rng.uniform(0.0, max_translation)
    return T


@dataclass
class Block:
    """One block of a registration pair."""

    views: list[int]  # indices into the item's views
    target_from_source: np.ndarray  # [4, 4] world_from_block

    @property
    def block_from_world(self) -> np.ndarray:
        return rigid_inverse(self.target_from_source)

    def cam_from_block(self, cam_from_world: np.ndarray) -> np.ndarray:
        """A view's pose ``[4, 4]`` in this block's perturbed frame."""
        return cam_from_world @ self.target_from_source

    def to_json(self, names: list[str]) -> dict:
        R = self.target_from_source[:3, :3]
        angle = math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
        return {"views": [names[i] for i in self.views],
                "target_from_source": self.target_from_source.tolist(), "rotation_deg": angle,
                "translation": float(np.linalg.norm(self.target_from_source[:3, 3]))}


def split_blocks(centers: np.ndarray, rng: np.random.Generator, max_angle: float,
                 max_translation: float, max_gap: float = 0.0, origin: np.ndarray | None = None) -> list[Block]:
    """Two blocks of camera ``centers [C, 3]`` by 2-means, each with a random perturbation.

    With ``max_gap > 0`` (radians) the pair is made partial: a band angle is drawn uniformly
    in ``[0, max_gap]`` and the views seen from ``origin [3]`` (the object's centre) within
    half of it of the plane between the two blocks belong to neither (``band_views``), so
    each block sees less of what the other sees.
    """
    labels = kmeans(centers, 2, rng)
    blocks = [Block([int(i) for i in np.flatnonzero(labels == b)],
                    random_rigid(rng, max_angle, max_translation)) for b in range(2)]
    if max_gap > 0:
        drop = band_views(centers, labels, rng.uniform(0.0, max_gap), origin)
        for b in blocks:
            b.views = [i for i in b.views if not drop[i]]
    return blocks


def band_views(centers: np.ndarray, labels: np.ndarray, gap: float, origin: np.ndarray | None) -> np.ndarray:
    """``[C]`` bool: the views within ``gap / 2`` (radians) of the plane through ``origin``
    perpendicular to the difference of the two blocks' mean viewing directions."""
    origin = centers.mean(0) if origin is None else np.asarray(origin, dtype=np.float64)
    d = centers - origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    axis = d[labels == 1].mean(0) - d[labels == 0].mean(0)
    axis /= np.linalg.norm(axis)
    return np.abs(np.arcsin(np.clip(d @ axis, -1.0, 1.0))) < gap / 2


def registration_json(blocks: list[Block], names: list[str]) -> dict:
    """The ground truth of a pair, with ``block0_from_block1`` (what pairwise registration recovers)."""
    b0, b1 = blocks
    return {
        "meaning": MEANING,
        "blocks": [b.to_json(names) for b in blocks],
        "block0_from_block1": (b0.block_from_world @ b1.target_from_source).tolist(),
    }
