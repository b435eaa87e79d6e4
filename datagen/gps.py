"""GPS-like position priors written into rendered photos as EXIF GPS tags.

The local frame is Blender's world (x east, y north, z up, metres); the conversion to and
from latitude/longitude is ``core.geo``'s, the same one SfM reads the tags back with.
"""

from __future__ import annotations

import math

from core.geo import GeoOrigin, exif_latlonalt, latlonalt_from_local, local_from_latlonalt  # noqa: F401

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
    """(lat, lon, alt) from an image's EXIF GPS tags (``core.geo``'s reader)."""
    return tuple(float(v) for v in exif_latlonalt(path))
