"""Ground truth of reference datasets for the benchmarks and tests, and a photo downscaler.

Strecha et al. (2008) ``*.camera`` files: 26 numbers, K (9, row-major), distortion (3),
R (9, row-major, camera-to-world rotation, i.e. ``world_from_cam``), C (3, centre), w h.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.errors import TesseraError


def read_strecha_camera(path: Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(K [3, 3], cam_from_world [4, 4], (width, height)) of one ``.camera`` file."""
    values = np.array(path.read_text().split(), dtype=np.float64)
    if values.shape != (26,):
        raise TesseraError(f"expected 26 numbers, found {values.size}", path)
    K, world_from_cam_R, C = values[:9].reshape(3, 3), values[12:21].reshape(3, 3), values[21:24]
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3] = world_from_cam_R.T
    cam_from_world[:3, 3] = -world_from_cam_R.T @ C
    return K, cam_from_world, (int(values[24]), int(values[25]))


def read_strecha_poses(folder: Path) -> dict[str, np.ndarray]:
    """``cam_from_world`` by image name (``0000.jpg``) of a ``gt_dense_cameras`` folder."""
    return {p.name[: -len(".camera")]: read_strecha_camera(p)[1] for p in sorted(folder.glob("*.camera"))}


def downscale_photos(src: Path, dst: Path, max_size: int, names: list[str] | None = None) -> list[str]:
    """Copies of the photos in ``src`` with their larger side at most ``max_size`` into ``dst``."""
    from PIL import Image

    dst.mkdir(parents=True, exist_ok=True)
    names = names or sorted(p.name for p in src.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    for name in names:
        if (dst / name).exists():
            continue
        with Image.open(src / name) as im:
            im.thumbnail((max_size, max_size), Image.LANCZOS)
            im.save(dst / name, quality=95)
    return names
