"""COLMAP ``points3D.bin`` / ``points3D.txt`` read with numpy alone (the add-on shows
sparse points inside Blender, where pycolmap is not loaded).

Binary layout (little-endian): uint64 count; per point uint64 id, 3 × float64 xyz,
3 × uint8 rgb, float64 error, uint64 track length L, then L × (uint32 image id,
uint32 point2D index).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from ..errors import TesseraError

_HEAD = struct.Struct("<Q3d3BdQ")  # id, xyz, rgb, error, track length


def read_points3d(model_dir: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(xyz [P, 3] float64, rgb [P, 3] uint8)`` of a COLMAP model folder."""
    model_dir = Path(model_dir)
    if (model_dir / "points3D.bin").is_file():
        return _read_bin(model_dir / "points3D.bin")
    if (model_dir / "points3D.txt").is_file():
        return _read_txt(model_dir / "points3D.txt")
    raise TesseraError("no points3D.bin or points3D.txt", model_dir)


def _read_bin(path: Path):
    data = path.read_bytes()
    if len(data) < 8:
        raise TesseraError("truncated points3D.bin", path)
    (n,) = struct.unpack_from("<Q", data, 0)
    xyz, rgb = np.empty((n, 3)), np.empty((n, 3), np.uint8)
    offset = 8
    try:
        for i in range(n):
            rec = _HEAD.unpack_from(data, offset)
            xyz[i], rgb[i] = rec[1:4], rec[4:7]
            offset += _HEAD.size + 8 * rec[8]
    except struct.error:
        raise TesseraError(f"truncated points3D.bin (point {i} of {n})", path) from None
    if offset > len(data):
        raise TesseraError(f"truncated points3D.bin (tracks need {offset} bytes, file has {len(data)})", path)
    return xyz, rgb


def _read_txt(path: Path):
    rows = [line.split() for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")]
    try:
        xyz = np.array([[float(v) for v in r[1:4]] for r in rows]).reshape(-1, 3)
        rgb = np.array([[int(v) for v in r[4:7]] for r in rows], dtype=np.uint8).reshape(-1, 3)
    except (ValueError, IndexError):
        raise TesseraError("malformed points3D.txt", path) from None
    return xyz, rgb
