"""``python -m core demo``: the pipeline on an embedded default scene, as far as it exists.

Today: builds a small synthetic scene (a ring of cameras around random Gaussians),
writes it in every format Tessera speaks (transforms.json, COLMAP, 3DGS PLY, .splat),
reads each back and prints its summary. Photos → cameras (SfM) and training land with
the structure-from-motion and splatting work.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .cameras import Camera, intrinsics, rigid_inverse
from .gaussians import Gaussians
from .info import describe
from .io.colmap import SparseModel, write_colmap
from .io.ply import write_ply
from .io.splat import write_splat
from .io.transforms import Frame, write_transforms


def ring(n: int, width: int = 160, height: int = 120, radius: float = 4.0) -> list[Camera]:
    """``n`` cameras on a ring at height 1, looking at the origin (Z up)."""
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        c = np.array([radius * np.cos(a), radius * np.sin(a), 1.0])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        world_from_cam = np.eye(4)
        world_from_cam[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
        world_from_cam[:3, 3] = c
        cams.append(Camera(width, height, intrinsics(150, 150, width / 2, height / 2),
                           rigid_inverse(world_from_cam)))
    return cams


def main(out: Path) -> int:
    out = Path(out)
    g = Gaussians.random(2000, sh_degree=1, seed=0)
    frames = [Frame(out / "images" / f"{i:03d}.png", c, "test" if i % 8 == 0 else "train")
              for i, c in enumerate(ring(16))]
    write_transforms(out / "transforms.json", frames)
    write_colmap(out / "sparse" / "0", SparseModel(frames, g.means, np.full((len(g), 3), 128, np.uint8)),
                 out / "images")
    write_ply(out / "gaussians.ply", g)
    write_splat(out / "gaussians.splat", g)
    print(f"demo scene written to {out}")
    for path in (out / "sparse" / "0", out / "gaussians.ply", out / "gaussians.splat"):
        print(f"\n== {path}")
        print("\n".join(describe(path)))
    print("\nnot yet in the demo: photos → cameras (SfM) and Gaussian training; they land with"
          " the SfM and splatting work.")
    return 0
