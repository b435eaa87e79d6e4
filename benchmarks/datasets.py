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


def view_overlap(cameras: list, depths: np.ndarray, stride: int = 8, tolerance: float = 0.03,
                 max_angle_deg: float = 45.0, chunk: int = 256) -> np.ndarray:
    """How much of each photo another photo sees, from a renderer's cameras and depth maps:
    ``[N, N]`` share of photo i's surface pixels (a grid every ``stride`` pixels; sky, of depth 0,
    is not counted) whose surface point
    (at i's depth ``depths [N, H, W]``, camera z) projects inside photo j, in front of it and
    at j's own depth within ``tolerance`` (relative), so occluded points do not count, and
    seen by the two cameras from directions at most ``max_angle_deg`` apart: beyond about
    45 degrees of viewpoint change SIFT features are no longer repeatable (Mikolajczyk et
    al., IJCV 2005), so such a point is shared in 3D but not in what the photos show.
    ``cameras``: ``core.cameras.Camera`` (pinhole, OpenCV axes), all of size W x H."""
    n, h, w = depths.shape
    v, u = np.mgrid[stride // 2:h:stride, stride // 2:w:stride]
    v, u = v.ravel(), u.ravel()
    K = np.array([c.K for c in cameras])  # [N, 3, 3]
    T = np.array([c.cam_from_world for c in cameras])  # [N, 4, 4]
    centres = np.array([c.center for c in cameras])  # [N, 3] world
    cos_max = np.cos(np.radians(max_angle_deg))
    out = np.zeros((n, n))
    for i in range(n):
        z = depths[i][v, u].astype(np.float64)  # [P]
        surface = np.isfinite(z) & (z > 0)  # datagen writes 0 for the sky: no shared view
        if not surface.any():
            continue
        z = z[surface]
        pix = np.stack([u[surface] + 0.5, v[surface] + 0.5, np.ones(len(z))], axis=1)  # [P, 3]
        cam = (np.linalg.inv(K[i]) @ pix.T).T * z[:, None]
        world = (np.linalg.inv(T[i]) @ np.c_[cam, np.ones(len(cam))].T)[:3]  # [3, P]
        for s in range(0, n, chunk):
            in_j = T[s:s + chunk, :3, :3] @ world + T[s:s + chunk, :3, 3:]  # [J, 3, P]
            zj = in_j[:, 2]
            uv = (K[s:s + chunk, :2, :2] @ (in_j[:, :2] / np.maximum(zj[:, None], 1e-9))) + K[s:s + chunk, :2, 2:]
            col, row = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
            inside = (zj > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
            jj = np.arange(s, min(s + chunk, n))[:, None].repeat(len(z), 1)
            seen = depths[jj, row.clip(0, h - 1), col.clip(0, w - 1)]
            ray_i = world - centres[i][:, None]  # [3, P]
            ray_j = world[None] - centres[s:s + chunk, :, None]  # [J, 3, P]
            cos = (ray_i[None] * ray_j).sum(1) / (np.linalg.norm(ray_i, axis=0) * np.linalg.norm(ray_j, axis=1))
            visible = inside & (np.abs(seen - zj) <= tolerance * zj) & (cos >= cos_max)
            out[i, s:s + chunk] = visible.mean(axis=1)
    return out


def retrieval_recall(pairs: np.ndarray, overlap: np.ndarray, k: int, threshold: float) -> float:
    """Recall at ``k`` of retrieved ``pairs [M, 2]`` (each photo with its k most similar):
    the truly overlapping photos of photo i are those sharing at least ``threshold`` of the
    view both ways (``min(overlap, overlap.T)``); recall is the share of them retrieved, out
    of at most k per photo (a photo with more than k cannot have them all in k)."""
    both = np.minimum(overlap, overlap.T)
    np.fill_diagonal(both, 0.0)
    truth = both >= threshold
    hit = np.zeros_like(truth)
    hit[pairs[:, 0], pairs[:, 1]] = True
    wanted = np.minimum(truth.sum(1), k)
    return float(np.minimum((hit & truth).sum(1), wanted).sum() / max(1, wanted.sum()))
