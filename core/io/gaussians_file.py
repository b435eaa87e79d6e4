"""Gaussians files by suffix: 3DGS PLY, .splat and .spz (numpy only; the add-on uses it)."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import TesseraError
from ..gaussians import Gaussians

SUFFIXES = (".ply", ".splat", ".spz")
FILTER_GLOB = ";".join(f"*{s}" for s in SUFFIXES)  # Blender file browsers
NAMES = "a .ply, .splat or .spz file"


def _codec(path: Path):
    from . import ply, splat, spz

    suffix = path.suffix.lower()
    table = {".ply": (ply.read_ply, ply.write_ply), ".splat": (splat.read_splat, splat.write_splat),
             ".spz": (spz.read_spz, spz.write_spz)}
    if suffix not in table:
        raise TesseraError(f"unknown Gaussians format {suffix or '(no suffix)'!r}: expected {NAMES}", path)
    return table[suffix]


def read_gaussians_file(path: str | os.PathLike) -> Gaussians:
    """Read ``path`` by its suffix; raises ``TesseraError`` naming it."""
    path = Path(path)
    if path.is_dir():
        raise TesseraError(f"is a folder, not {NAMES}", path)
    return _codec(path)[0](path)


def write_gaussians_file(path: str | os.PathLike, g: Gaussians) -> None:
    """Write ``g`` by the suffix of ``path`` (atomically, like each format's writer)."""
    path = Path(path)
    _codec(path)[1](path, g)
