"""Scene-scale trajectories: an aerial lawnmower survey and a street-level drive (OpenCV cameras)."""

from __future__ import annotations

import math

import numpy as np

from core.cameras import Camera, focal_from_fov, intrinsics

from .views import heading_pitch_roll


def pinhole(width: int, height: int, fov: float) -> np.ndarray:
    """``K [3, 3]`` with horizontal field of view ``fov`` (radians), principal point at the centre."""
    f = focal_from_fov(fov, width)
    return intrinsics(f, f, width / 2, height / 2)


def lawnmower(n: int, half_size: float) -> tuple[np.ndarray, np.ndarray]:
    """``n`` ground positions ``[n, 2]`` on back-and-forth lines over the square ``[-half, half]^2``,
    and the flight heading at each ``[n]`` (radians)."""
    rows = max(1, round(math.sqrt(n)))
    cols = math.ceil(n / rows)
    ys = np.linspace(-half_size, half_size, rows) if rows > 1 else np.zeros(1)
    xs = np.linspace(-half_size, half_size, cols) if cols > 1 else np.zeros(1)
    pos, heading = [], []
    for r, y in enumerate(ys):
        forward = r % 2 == 0
        for x in xs if forward else xs[::-1]:
            pos.append((x, y))
            heading.append(0.0 if forward else math.pi)
    return np.array(pos[:n]), np.array(heading[:n])


def aerial_cameras(n: int, half_size: float, altitude: float, oblique: float, width: int, height: int,
                   fov: float, rng: np.random.Generator) -> list[Camera]:
    """A survey: even images look straight down, odd ones are tilted ``oblique`` (radians) from nadir,
    turning through four headings; positions, height and attitude wobble a little."""
    K = pinhole(width, height, fov)
    ground, flight = lawnmower(n, 0.75 * half_size)
    cams = []
    for i, ((x, y), h) in enumerate(zip(ground, flight)):
        centre = np.array([x, y, altitude]) + rng.normal(scale=[0.5, 0.5, 1.0])
        tilt = 0.0 if i % 2 == 0 else oblique
        heading = h + (i // 2 % 4) * math.pi / 2 + rng.normal(scale=math.radians(3))
        pitch = math.pi / 2 - tilt + rng.normal(scale=math.radians(2))
        cams.append(Camera(width, height, K, heading_pitch_roll(centre, heading, pitch,
                                                                rng.normal(scale=math.radians(2)))))
    return cams


def street_path(roads: np.ndarray) -> np.ndarray:
    """A serpentine drive ``[M, 2]`` along every east-west street, joined by the end north-south ones."""
    points = []
    for k, y in enumerate(roads):
        xs = (roads[0], roads[-1]) if k % 2 == 0 else (roads[-1], roads[0])
        points += [(xs[0], y), (xs[1], y)]
    return np.array(points, dtype=np.float64)


def sample_path(path: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points ``[n, 2]`` evenly spaced along the polyline ``path [M, 2]``, and its heading ``[n]``."""
    seg = np.diff(path, axis=0)
    length = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(length)])
    s = (np.arange(n) + 0.5) * cum[-1] / n
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = (s - cum[k]) / length[k]
    pos = path[k] + t[:, None] * seg[k]
    return pos, np.arctan2(seg[k, 1], seg[k, 0])


def street_cameras(n: int, roads: np.ndarray, height: float, width: int, height_px: int, fov: float,
                   rng: np.random.Generator) -> list[Camera]:
    """A drive at ``height`` metres, in the right-hand lane, looking ahead and to either side in turn."""
    K = pinhole(width, height_px, fov)
    pos, heading = sample_path(street_path(roads), n)
    right = np.stack([np.sin(heading), -np.cos(heading)], -1)
    offsets = np.radians([0.0, 40.0, -40.0])
    cams = []
    for i in range(n):
        xy = pos[i] + 1.8 * right[i] + rng.normal(scale=0.1, size=2)
        centre = np.array([xy[0], xy[1], height + rng.normal(scale=0.03)])
        yaw = heading[i] + offsets[i % 3] + rng.normal(scale=math.radians(2))
        pitch = math.radians(3) + rng.normal(scale=math.radians(1))
        cams.append(Camera(width, height_px, K, heading_pitch_roll(centre, yaw, pitch,
                                                                   rng.normal(scale=math.radians(1)))))
    return cams
