"""Tiny deterministic cameras and scenes for tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.cameras import Camera, intrinsics, rigid_inverse


def look_at(center: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV ``cam_from_world [4, 4]`` of a camera at ``center`` looking at ``target``."""
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.stack([x, y, z], axis=1)
    world_from_cam[:3, 3] = center
    return rigid_inverse(world_from_cam)


def ring_cameras(n: int, width: int = 64, height: int = 48, radius: float = 4.0, seed: int = 0,
                 distorted: bool = False) -> list[Camera]:
    """``n`` cameras on a jittered ring around the origin, looking at it."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + rng.uniform(-0.1, 0.1)
        c = np.array([radius * np.cos(a), radius * np.sin(a), rng.uniform(0.5, 2.0)])
        K = intrinsics(width * 0.9 + rng.uniform(-2, 2), width * 0.9 + rng.uniform(-2, 2),
                       width / 2 + rng.uniform(-3, 3), height / 2 + rng.uniform(-3, 3))
        dist = rng.normal(scale=[0.05, 0.01, 0.001, 0.001, 0.0]) if distorted else np.zeros(5)
        cams.append(Camera(width, height, K, look_at(c, rng.normal(scale=0.1, size=3)), dist))
    return cams


def write_png(path: Path, width: int, height: int, seed: int = 0) -> Path:
    """A small random RGB PNG."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rng.integers(0, 255, (height, width, 3), dtype=np.uint8)).save(path)
    return path
