"""Per-view files from a render's passes: metric z-depth (OpenEXR), object mask (PNG), JPEG with EXIF.

EXR files go through ``datagen.exr`` (not the OpenEXR package, which crashes inside Blender).

Depth is camera-space z (distance along the optical axis, metres), not the distance along
the ray; pixels that see no surface hold 0. The mask is 255 where the rendered alpha is
at least 0.5. Images are ``[H, W]`` arrays, row 0 at the top.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .exr import ZIP, read_exr, write_exr

NO_HIT = 1e9  # Cycles' depth for rays that hit nothing is ~1e10


def read_passes(path: Path) -> dict[str, np.ndarray]:
    """Passes of a Blender multilayer EXR by pass name: ``"Depth" [H, W]``, ``"Alpha" [H, W]``."""
    out = {}
    for name, pixels in read_exr(path).items():
        if name.endswith(".Depth.Z"):
            out["Depth"] = pixels.astype(np.float32)
        elif name.endswith(".Combined.A"):
            out["Alpha"] = pixels.astype(np.float32)
    missing = {"Depth", "Alpha"} - set(out)
    if missing:
        raise RuntimeError(f"{path}: the render has no {', '.join(sorted(missing))} pass")
    return out


def metric_depth(depth_pass: np.ndarray) -> np.ndarray:
    """Camera-space z ``[H, W]`` float32 from Cycles' depth pass (planar z already), 0 for no hit."""
    d = np.asarray(depth_pass, dtype=np.float32)
    return np.where(np.isfinite(d) & (d < NO_HIT), d, 0.0).astype(np.float32)


def write_depth(path: Path, depth: np.ndarray) -> None:
    """``depth [H, W]`` as a one-channel ("Z") float32 OpenEXR, ZIP-compressed."""
    write_exr(path, {"Z": depth}, ZIP)


def read_depth(path: Path) -> np.ndarray:
    """The ``[H, W]`` depth written by ``write_depth``."""
    return read_exr(path)["Z"].astype(np.float32)


def write_mask(path: Path, alpha: np.ndarray) -> None:
    """An 8-bit PNG mask: 255 where ``alpha [H, W] >= 0.5``, else 0."""
    from PIL import Image

    Image.fromarray(np.where(alpha >= 0.5, 255, 0).astype(np.uint8), mode="L").save(path)


def write_jpeg(src_png: Path, path: Path, exif=None, quality: int = 95) -> None:
    """Re-encode the PNG ``src_png`` as a JPEG, with ``exif`` (a ``PIL.Image.Exif``) if given."""
    from PIL import Image

    with Image.open(src_png) as im:
        rgb = im.convert("RGB")
    kwargs = {"quality": quality}
    if exif is not None:
        kwargs["exif"] = exif
    rgb.save(path, "JPEG", **kwargs)
