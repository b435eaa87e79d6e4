"""The input photos: found, checked to decode, corrupt ones skipped and listed."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import TesseraError

PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@dataclass
class Photos:
    """Usable photos of an input folder, by name relative to it (``/``-separated)."""

    root: Path
    names: list[str]  # sorted
    skipped: dict[str, str] = field(default_factory=dict)  # name -> why it was skipped


def _decodes(path: Path) -> str | None:
    """None if the image decodes fully, else the reason it does not."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.load()
            if im.width < 16 or im.height < 16:
                return f"too small ({im.width}x{im.height})"
    except Exception as e:  # PIL raises many types for corrupt files
        return f"cannot decode: {e}"
    return None


def find_photos(root: str | Path) -> Photos:
    """All decodable photos under ``root``; raises unless at least two are usable."""
    root = Path(root)
    if root.is_file():
        raise TesseraError("--images must be a folder of photos, this is a file", root)
    if not root.is_dir():
        raise TesseraError("image folder does not exist", root)
    files = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES
                   and not any(part.startswith(".") for part in p.relative_to(root).parts))
    photos = Photos(root.resolve(), [])
    for p in files:
        name = p.relative_to(root).as_posix()
        reason = _decodes(p)
        if reason is None:
            photos.names.append(name)
        else:
            photos.skipped[name] = reason
    if len(photos.names) < 2:
        listed = "; ".join(f"{n}: {r}" for n, r in photos.skipped.items())
        raise TesseraError(f"{len(photos.names)} usable photos, need at least 2"
                           + (f" (skipped {listed})" if listed else ""), root)
    return photos
