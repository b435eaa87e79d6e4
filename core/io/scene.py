"""A scene folder: images, transforms.json (or a COLMAP model), optional sparse points
and optional ``gaussians.ply``; read into one ``Scene`` used by every later command.

Layout::

    scene/
      transforms.json | transforms_{train,val,test}.json
      images/...               (any paths the transforms name)
      sparse/0/ or sparse/     optional COLMAP model (cameras, images, points3D)
      gaussians.ply            optional trained Gaussians
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import TesseraError
from .transforms import Frame, read_transforms, transforms_files


@dataclass
class Scene:
    root: Path
    frames: list[Frame]
    sparse_dir: Path | None = None  # COLMAP model folder, when present
    points: np.ndarray | None = None  # [P, 3] sparse points (world), when loaded
    colors: np.ndarray | None = None  # [P, 3] uint8
    gaussians_path: Path | None = None

    def split(self, name: str) -> list[Frame]:
        return [f for f in self.frames if f.split == name]


def find_sparse(root: Path) -> Path | None:
    """The COLMAP model folder of a scene: ``sparse/0`` or ``sparse``, if either has one."""
    for d in (root / "sparse" / "0", root / "sparse"):
        if any((d / f"cameras{s}").is_file() for s in (".bin", ".txt")):
            return d
    return None


def read_scene(root: str | os.PathLike, load_points: bool = True) -> Scene:
    """Read a scene folder. ``load_points`` reads the sparse model's points (needs pycolmap)."""
    root = Path(root)
    if not root.is_dir():
        raise TesseraError("scene folder does not exist", root)
    sparse = find_sparse(root)
    if transforms_files(root):
        frames = read_transforms(root)
    elif sparse is not None:
        from .colmap import read_colmap

        frames = read_colmap(sparse, root / "images").frames
    else:
        raise TesseraError("not a scene folder: no transforms.json and no sparse/ COLMAP model", root)
    scene = Scene(root, frames, sparse)
    if load_points and sparse is not None:
        from .colmap import read_colmap

        model = read_colmap(sparse, root / "images")
        scene.points, scene.colors = model.points, model.colors
    if (root / "gaussians.ply").is_file():
        scene.gaussians_path = root / "gaussians.ply"
    return scene
