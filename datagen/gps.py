"""GPS-like position priors: local metres <-> latitude/longitude, and EXIF GPS tags.

The local frame is Blender's world: x east, y north, z up, metres, its origin at a fixed
geodetic point. The conversion is the local tangent-plane (equirectangular) one on the
WGS84 ellipsoid: exact inverse of itself and accurate to centimetres over a few km,
far below GPS noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


def _dms(value: float) -> tuple[float, float, float]:
    """Degrees, minutes, seconds of ``abs(value)`` degrees."""
    v = abs(value)
    d = math.floor(v)
    m = math.floor((v - d) * 60)
    return float(d), float(m), round((v - d - m / 60) * 3600, 4)


def exif_gps(lat: float, lon: float, alt: float, sigma: float | None = None):
    """A ``PIL.Image.Exif`` whose GPS IFD holds the position (and its horizontal error, metres)."""
    from PIL import ExifTags, Image

    G = ExifTags.GPS
    gps = {
        G.GPSVersionID: b"\x02\x03\x00\x00",
        G.GPSLatitudeRef: "N" if lat >= 0 else "S",
        G.GPSLatitude: _dms(lat),
        G.GPSLongitudeRef: "E" if lon >= 0 else "W",
        G.GPSLongitude: _dms(lon),
        G.GPSAltitudeRef: b"\x00" if alt >= 0 else b"\x01",
        G.GPSAltitude: round(abs(alt), 3),
        G.GPSMapDatum: "WGS-84",
    }
    if sigma is not None:
        gps[G.GPSHPositioningError] = round(float(sigma), 3)
    exif = Image.Exif()
    exif[ExifTags.IFD.GPSInfo] = gps
    return exif


def read_exif_gps(path) -> tuple[float, float, float]:
    """(lat, lon, alt) from an image's EXIF GPS tags."""
    from PIL import ExifTags, Image

    G = ExifTags.GPS
    with Image.open(path) as im:
        gps = im.getexif().get_ifd(ExifTags.IFD.GPSInfo)
    lat = sum(float(x) / 60**i for i, x in enumerate(gps[G.GPSLatitude]))
    lon = sum(float(x) / 60**i for i, x in enumerate(gps[G.GPSLongitude]))
    alt = float(gps[G.GPSAltitude]) * (-1 if gps.get(G.GPSAltitudeRef) == b"\x01" else 1)
    lat = -lat if gps[G.GPSLatitudeRef] == "S" else lat
    return lat, -lon if gps[G.GPSLongitudeRef] == "W" else lon, alt
