"""Camera poses: views spread around an object, and orientation helpers (OpenCV axes, Z-up world)."""

from __future__ import annotations

import math

import numpy as np

from core.cameras import Camera, focal_from_fov, intrinsics, rigid_inverse

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def look_at(center: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV ``cam_from_world [4, 4]`` of a camera at ``center`` looking at ``target``, image up ~ ``up``."""
    z = np.asarray(target, dtype=np.float64) - center
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    if abs(z @ up) > 0.999 * np.linalg.norm(up):  # looking straight along up: any image up will do
        up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    return _cam_from_axes(center, x, np.cross(z, x), z)


def heading_pitch_roll(center: np.ndarray, heading: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """OpenCV ``cam_from_world [4, 4]`` from angles in radians.

    ``heading``: direction of view in the ground plane, counter-clockwise from +x (east);
    ``pitch``: angle below the horizon (pi/2 looks straight down, the image top then
    pointing along ``heading``); ``roll``: about the optical axis, clockwise in the image.
    """
    h = np.array([math.cos(heading), math.sin(heading), 0.0])
    forward = math.cos(pitch) * h + math.sin(pitch) * np.array([0.0, 0.0, -1.0])
    right = np.array([h[1], -h[0], 0.0])
    down = np.cross(forward, right)
    c, s = math.cos(roll), math.sin(roll)
    return _cam_from_axes(center, c * right + s * down, c * down - s * right, forward)


def _cam_from_axes(center, x, y, z) -> np.ndarray:
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.stack([x, y, z], axis=1)
    world_from_cam[:3, 3] = center
    return rigid_inverse(world_from_cam)


def fibonacci_directions(n: int, min_z: float, rng: np.random.Generator, jitter: float) -> np.ndarray:
    """``n`` unit vectors ``[n, 3]`` spread evenly over the sphere cap ``z >= min_z``.

    A Fibonacci spiral (equal-area bands in z, golden-angle steps in azimuth) with a random
    azimuth offset; each direction is then tilted by up to ``jitter`` radians.
    """
    i = np.arange(n) + 0.5
    z = 1.0 - (1.0 - min_z) * i / n
    azimuth = GOLDEN_ANGLE * i + rng.uniform(0, 2 * np.pi)
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    d = np.stack([r * np.cos(azimuth), r * np.sin(azimuth), z], -1)
    d += rng.normal(scale=jitter, size=d.shape)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def object_cameras(center: np.ndarray, radius: float, views: int, width: int, height: int, fov: float,
                   distance_range: tuple[float, float], min_elevation: float,
                   rng: np.random.Generator) -> list[Camera]:
    """``views`` cameras around a bounding sphere (``center [3]``, ``radius``), all looking at it.

    Distances are ``radius / sin(fov / 2)`` (the sphere just fills the narrower field of
    view) times a factor drawn from ``distance_range``; ``min_elevation`` (radians) is the
    lowest viewing elevation; ``fov`` is horizontal for the shared pinhole ``K``.
    """
    f = focal_from_fov(fov, width)
    K = intrinsics(f, f, width / 2, height / 2)
    fit = radius / math.sin(0.5 * min(fov, 2 * math.atan(0.5 * height / f)))
    dirs = fibonacci_directions(views, math.sin(min_elevation), rng, jitter=0.15 / math.sqrt(max(views, 1)))
    cams = []
    for d in dirs:
        eye = center + d * fit * rng.uniform(*distance_range)
        target = center + rng.normal(scale=0.05 * radius, size=3)
        cams.append(Camera(width, height, K, look_at(eye, target)))
    return cams
