"""Position priors: a JSON file or the photos' EXIF GPS, as points in a local metric frame.

File formats: ``{image_name: [x, y, z]}`` (metres, any local frame), or datagen's
``priors.json`` (``{"frames": [{"file_path": ..., "position": [x, y, z]}, ...]}``).
EXIF GPS (WGS84 latitude, longitude, altitude) becomes local east-north-up metres around
the first photo's position (tangent plane through it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import TesseraError

WGS84_A = 6378137.0  # semi-major axis, m
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


def ecef_from_lla(lla: np.ndarray) -> np.ndarray:
    """Earth-centred coordinates ``[N, 3]`` (m) of latitude, longitude (degrees), altitude (m) ``[N, 3]``."""
    lat, lon, alt = np.deg2rad(lla[:, 0]), np.deg2rad(lla[:, 1]), lla[:, 2]
    n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(lat) ** 2)
    return np.stack([(n + alt) * np.cos(lat) * np.cos(lon), (n + alt) * np.cos(lat) * np.sin(lon),
                     (n * (1 - WGS84_E2) + alt) * np.sin(lat)], axis=1)


def enu_from_lla(lla: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """East-north-up metres ``[N, 3]`` of ``lla [N, 3]`` in the tangent plane at ``origin [3]``."""
    lat, lon = np.deg2rad(origin[0]), np.deg2rad(origin[1])
    enu_from_ecef = np.array([
        [-np.sin(lon), np.cos(lon), 0.0],
        [-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), np.cos(lat)],
        [np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)]])
    d = ecef_from_lla(lla) - ecef_from_lla(np.asarray(origin, np.float64)[None])
    return d @ enu_from_ecef.T


def _rational(v) -> float:
    return float(v[0]) / float(v[1]) if isinstance(v, tuple) else float(v)


def exif_lla(path: Path) -> np.ndarray | None:
    """(lat, lon, alt) of a photo's EXIF GPS block, or None if it has none."""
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


def priors_from_exif(root: Path, names: list[str]) -> dict[str, np.ndarray]:
    """Local ENU positions of the photos with EXIF GPS; raises if none has any."""
    lla = {n: v for n in names if (v := exif_lla(root / n)) is not None}
    if not lla:
        raise TesseraError("--priors exif: no photo has EXIF GPS", root)
    values = np.array(list(lla.values()))
    enu = enu_from_lla(values, values[0])
    return dict(zip(lla, enu))


def _load_file(path: Path) -> dict[str, list]:
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise TesseraError(f"cannot read priors: {e.strerror}", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TesseraError(f"priors are not valid JSON: {e}", path) from None
    if isinstance(data, dict) and isinstance(data.get("frames"), list):  # datagen's priors.json
        try:
            return {Path(f["file_path"]).name: f["position"] for f in data["frames"]}
        except (TypeError, KeyError):
            raise TesseraError("priors 'frames' need 'file_path' and 'position'", path) from None
    if not isinstance(data, dict):
        raise TesseraError("priors must be a JSON object {image_name: [x, y, z]}", path)
    return data


def priors_from_file(path: Path, names: list[str], skipped=()) -> dict[str, np.ndarray]:
    """Positions by photo name; keys may be the name relative to the image folder or its file name.
    Keys naming ``skipped`` (corrupt) photos are ignored; others that name no photo raise."""
    raw = _load_file(path)
    by_key = {n: n for n in names} | {Path(n).name: n for n in names}
    ignored = set(skipped) | {Path(n).name for n in skipped}
    raw = {k: v for k, v in raw.items() if k not in ignored or k in by_key}
    unknown = sorted(k for k in raw if k not in by_key)
    if unknown:
        shown = ", ".join(unknown[:5]) + (f" and {len(unknown) - 5} more" if len(unknown) > 5 else "")
        raise TesseraError(f"priors name {len(unknown)} unknown images ({shown}); "
                           "keys must be image names in --images", path)
    out = {}
    for key, value in raw.items():
        v = np.asarray(value, dtype=np.float64) if _is_numeric(value) else None
        if v is None or v.shape != (3,) or not np.isfinite(v).all():
            raise TesseraError(f"prior of {key!r} is not three finite numbers [x, y, z]", path)
        out[by_key[key]] = v
    return out


def _is_numeric(value) -> bool:
    number = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)  # noqa: E731
    return isinstance(value, list) and all(number(x) for x in value)


def read_priors(spec: str, root: Path, names: list[str], skipped=()) -> dict[str, np.ndarray]:
    """Priors from ``spec`` ('' none, 'exif', or a file path) for the usable photos ``names``."""
    if not spec:
        return {}
    if spec == "exif":
        return priors_from_exif(root, names)
    path = Path(spec)
    if not path.is_file():
        raise TesseraError("priors file does not exist", path)
    return priors_from_file(path, names, skipped)
