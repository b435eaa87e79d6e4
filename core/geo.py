"""GPS ↔ a local metric frame, and EXIF GPS tags: the one place for both (numpy, PIL).

The local frame is east-north-up metres with its origin at a geodetic point (datagen's
Blender world: x east, y north, z up). The conversion is the local tangent-plane
(equirectangular) one on the WGS84 ellipsoid: an exact inverse of itself and accurate to
centimetres over a few km, far below GPS noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

WGS84_A = 6378137.0  # semi-major axis, metres
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


@dataclass
class GeoOrigin:
    """The geodetic point at the local frame's origin."""

    lat: float  # degrees
    lon: float  # degrees
    alt: float  # metres above the ellipsoid

    def radii(self) -> tuple[float, float]:
        """Meridian and prime-vertical radii of curvature at the origin, metres."""
        s2 = math.sin(math.radians(self.lat)) ** 2
        w = math.sqrt(1 - WGS84_E2 * s2)
        return WGS84_A * (1 - WGS84_E2) / w**3, WGS84_A / w


def latlonalt_from_local(points: np.ndarray, origin: GeoOrigin) -> np.ndarray:
    """``[N, 3]`` (lat deg, lon deg, alt m) of local points ``[N, 3]`` (east, north, up)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    m, n = origin.radii()
    lat = origin.lat + np.degrees(p[:, 1] / m)
    lon = origin.lon + np.degrees(p[:, 0] / (n * math.cos(math.radians(origin.lat))))
    return np.stack([lat, lon, origin.alt + p[:, 2]], -1)


def local_from_latlonalt(lla: np.ndarray, origin: GeoOrigin) -> np.ndarray:
    """Local points ``[N, 3]`` of geodetic ``[N, 3]`` (lat deg, lon deg, alt m); inverse of the above."""
    g = np.asarray(lla, dtype=np.float64).reshape(-1, 3)
    m, n = origin.radii()
    east = np.radians(g[:, 1] - origin.lon) * n * math.cos(math.radians(origin.lat))
    north = np.radians(g[:, 0] - origin.lat) * m
    return np.stack([east, north, g[:, 2] - origin.alt], -1)


def _rational(v) -> float:
    return float(v[0]) / float(v[1]) if isinstance(v, tuple) else float(v)


def exif_latlonalt(path: Path) -> np.ndarray | None:
    """(lat deg, lon deg, alt m) of a photo's EXIF GPS block, or None if it has none."""
    from PIL import Image

    with Image.open(path) as im:
        gps = im.getexif().get_ifd(0x8825)
    if 2 not in gps or 4 not in gps:
        return None
    dms = lambda v: sum(_rational(x) / 60**i for i, x in enumerate(v))  # noqa: E731
    lat = dms(gps[2]) * (-1 if gps.get(1, "N") in ("S", b"S") else 1)
    lon = dms(gps[4]) * (-1 if gps.get(3, "E") in ("W", b"W") else 1)
    alt = _rational(gps.get(6, 0.0)) * (-1 if gps.get(5, 0) in (1, b"\x01") else 1)
    return np.array([lat, lon, alt])
