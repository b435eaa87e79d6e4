"""The ``.splat`` format of web viewers (antimatter15/splat): 32 bytes a splat, no header.

Per splat, little-endian: position 3 × float32, scale 3 × float32 (standard deviations,
not logs), colour RGBA 4 × uint8 (RGB from the DC term, A the opacity), rotation
4 × uint8 (normalised wxyz quaternion mapped from [-1, 1] to [0, 255] as q·128 + 128).
Only the DC colour survives; splats are sorted by decreasing size × opacity, as the
viewers expect.

numpy only: the add-on imports this inside Blender.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import TesseraError
from ..gaussians import SH_C0, Gaussians
from .atomic import atomic_write
from .ply import check_finite

SPLAT_DTYPE = np.dtype(
    [("position", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rot", "u1", 4)]
)
assert SPLAT_DTYPE.itemsize == 32


def gaussians_to_splat(g: Gaussians) -> np.ndarray:
    """Structured ``[N]`` array in .splat layout, sorted by decreasing size × opacity."""
    opacity = g.opacities
    order = np.argsort(-np.exp(g.log_scales.sum(axis=1)) * opacity, kind="stable")
    out = np.empty(len(g), dtype=SPLAT_DTYPE)
    out["position"] = g.means[order]
    out["scale"] = np.exp(g.log_scales[order])
    rgb = g.base_colors[order]
    rgba = np.concatenate([rgb, opacity[order, None]], axis=1)
    out["rgba"] = np.clip(rgba * 255.0, 0, 255).round().astype(np.uint8)
    q = g.quats[order]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    out["rot"] = np.clip(q * 128.0 + 128.0, 0, 255).round().astype(np.uint8)
    return out


def write_splat(path: str | os.PathLike, g: Gaussians) -> None:
    """Write ``g`` as a .splat file, atomically."""
    check_finite(g, path)
    data = gaussians_to_splat(g)
    with atomic_write(path) as f:
        f.write(data.tobytes())


def read_splat(path: str | os.PathLike) -> Gaussians:
    """Read a .splat file into ``Gaussians`` (SH degree 0; lossy colour and rotation)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise TesseraError(f"cannot read: {e.strerror}", path) from None
    if len(data) % SPLAT_DTYPE.itemsize:
        raise TesseraError(f"size {len(data)} bytes is not a multiple of 32: not a .splat file", path)
    s = np.frombuffer(data, dtype=SPLAT_DTYPE)
    if not np.isfinite(s["position"]).all() or not np.isfinite(s["scale"]).all():
        raise TesseraError("non-finite positions or scales", path)
    if (s["scale"] <= 0).any():
        raise TesseraError("non-positive scales: not a .splat file", path)
    rgba = s["rgba"].astype(np.float32) / 255.0
    alpha = np.clip(rgba[:, 3], 1e-6, 1 - 1e-6)
    q = (s["rot"].astype(np.float32) - 128.0) / 128.0
    q[np.linalg.norm(q, axis=1) == 0] = (1, 0, 0, 0)
    return Gaussians(
        means=s["position"].astype(np.float32),
        quats=q,
        log_scales=np.log(s["scale"]).astype(np.float32),
        opacity_logits=np.log(alpha / (1 - alpha)).astype(np.float32),
        sh=((rgba[:, None, :3] - 0.5) / SH_C0).astype(np.float32),
    )
