"""A tiny scene rendered from known Gaussians, for training tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from core.cameras import Camera, intrinsics
from core.gaussians import Gaussians
from core.io.transforms import Frame, write_transforms
from core.splat.render import rasterize
from tests.helpers.scenes import look_at


def ground_truth(n: int = 300, seed: int = 0) -> Gaussians:
    g = Gaussians.random(n, sh_degree=0, seed=seed, extent=0.5)
    g.log_scales = np.random.default_rng(seed).uniform(-3.2, -2.2, (n, 3)).astype(np.float32)
    g.opacity_logits = np.full(n, 2.0, np.float32)
    return g


def strip_ground_truth(n: int = 1200, seed: int = 0) -> Gaussians:
    """Flat coloured splats on a 4 × 1 ground strip (z ≈ 0), a miniature aerial scene."""
    rng = np.random.default_rng(seed)
    g = Gaussians.random(n, sh_degree=0, seed=seed)
    g.means = np.c_[rng.uniform(-2, 2, n), rng.uniform(-0.5, 0.5, n), rng.normal(0, 0.02, n)].astype(np.float32)
    g.log_scales = np.c_[rng.uniform(-3.2, -2.4, (n, 2)), np.full(n, -4.5)].astype(np.float32)
    g.opacity_logits = np.full(n, 3.0, np.float32)
    return g


def nadir_cameras(n_views: int, size: int) -> list[Camera]:
    """Cameras 1.2 above the strip, looking down, along its length (x)."""
    cams = []
    for i in range(n_views):
        x = -1.9 + 3.8 * i / (n_views - 1)
        eye = np.array([x, 0.1 * np.sin(i), 1.2])
        cams.append(Camera(size, size, intrinsics(size * 0.8, size * 0.8, size / 2, size / 2),
                           look_at(eye, np.array([x + 0.05, 0.0, 0.0]), up=(0.0, 1.0, 0.0))))
    return cams


def make_scene(root: Path, n_views: int = 10, size: int = 32, seed: int = 0, points: bool = False,
               layout: str = "object", alpha: bool = False) -> Path:
    """``root`` with images/ and transforms.json (every 5th view in the test split); with
    ``points``, a sparse/0 COLMAP model whose points are the true means plus noise; with
    ``alpha``, RGBA photos (transparent where no Gaussian is) instead of RGB on white."""
    from PIL import Image

    g = ground_truth(seed=seed) if layout == "object" else strip_ground_truth(seed=seed)
    t = {k: torch.tensor(getattr(g, k)) for k in ("means", "quats", "log_scales", "opacity_logits", "sh")}
    frames = []
    strip = nadir_cameras(n_views, size) if layout == "strip" else None
    for i in range(n_views):
        a = 2 * np.pi * i / n_views
        eye = np.array([2.2 * np.cos(a), 2.2 * np.sin(a), 0.8 + 0.3 * np.sin(3 * a)])
        cam = strip[i] if strip else Camera(size, size, intrinsics(size * 1.1, size * 1.1, size / 2, size / 2),
                                            look_at(eye, np.zeros(3)))
        out = rasterize(t["means"], t["quats"], t["log_scales"], t["opacity_logits"], t["sh"],
                        torch.tensor(cam.K, dtype=torch.float32),
                        torch.tensor(cam.cam_from_world, dtype=torch.float32), size, size,
                        background=torch.zeros(3) if alpha else torch.ones(3))
        path = root / "images" / f"{i:03d}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        pixels = out.rgb.clamp(0, 1).numpy()
        if alpha:  # straight (unpremultiplied) colour beside its alpha
            opacity = out.alpha.reshape(size, size, 1).clamp(0, 1).numpy()
            straight = np.where(opacity > 1e-3, pixels / np.maximum(opacity, 1e-3), 0).clip(0, 1)
            pixels = np.concatenate([straight, opacity], -1)
        Image.fromarray((pixels * 255 + 0.5).astype(np.uint8)).save(path)
        frames.append(Frame(path, cam, "test" if i % 5 == 0 else "train"))
    write_transforms(root / "transforms.json", frames)
    if points:
        from core.io.colmap import SparseModel, write_colmap

        rng = np.random.default_rng(seed + 1)
        xyz = g.means + rng.normal(scale=0.01, size=g.means.shape)
        rgb = np.clip(g.base_colors * 255, 0, 255).astype(np.uint8)
        write_colmap(root / "sparse" / "0", SparseModel(frames, xyz, rgb), root / "images")
    return root
