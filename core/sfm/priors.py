"""Position priors: a JSON file or the photos' EXIF GPS, as points in a local metric frame.

File formats: ``{image_name: [x, y, z]}`` (metres, any local frame), or datagen's
``priors.json`` (``{"frames": [{"file_path": ..., "position": [x, y, z]}, ...]}``).
EXIF GPS (WGS84 latitude, longitude, altitude) becomes local east-north-up metres around
the first photo's position (``core.geo``: the tangent plane through it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import TesseraError
from ..geo import GeoOrigin, exif_latlonalt, local_from_latlonalt
from ..io.transforms import read_json
from .config import Priors

def priors_from_exif(root: Path, names: list[str]) -> dict[str, np.ndarray]:
    """Local ENU positions of the photos with EXIF GPS; raises if none has any."""
    lla = {n: v for n in names if (v := exif_latlonalt(root / n)) is not None}
    if not lla:
        raise TesseraError("--priors exif: no photo has EXIF GPS", root)
    values = np.array(list(lla.values()))
    enu = local_from_latlonalt(values, GeoOrigin(*values[0]))
    return dict(zip(lla, enu))


def _load_file(path: Path) -> dict[str, list]:
    data = read_json(path, "priors")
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


def read_priors(spec: Priors | str, root: Path, names: list[str], skipped=()) -> dict[str, np.ndarray]:
    """Priors named by ``spec`` (none, EXIF GPS, or a file) for the usable photos ``names``."""
    spec = Priors.parse(spec)
    if spec.exif:
        return priors_from_exif(root, names)
    if spec.file is None:
        return {}
    path = spec.file
    if not path.is_file():
        raise TesseraError("priors file does not exist", path)
    return priors_from_file(path, names, skipped)
