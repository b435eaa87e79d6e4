"""A trained Gaussian field as registration sees it: loaded, cleaned, reduced to points.

Cleaning (``clean``), in order, each step counted in ``Field.removed``:
1. non-finite and nearly transparent Gaussians (opacity < ``min_opacity``);
2. with cameras (a trained output folder names its scene): Gaussians that fewer than
   ``min_views`` training cameras see (in front, inside the image) — background and
   floaters outside the cameras' common view; and when the photos have an alpha channel
   (object captures), Gaussians that fall on transparent pixels (alpha < 0.5, the mask
   grown by 1 % of the image size) in at least half of the views that see them:
   background-coloured haze, which a field trained on a plain background holds wherever
   the background showed (visual-hull carving);
3. blobs whose largest axis exceeds ``max_scale`` × the diagonal of the field's robust box
   (the 1st–99th percentile of the means): backgrounds and sky;
4. isolated Gaussians: the mean distance to their 8 nearest neighbours above the median
   plus 3 × its median absolute deviation (statistical outlier removal).
Surface points are the opacity-weighted centres of the remaining Gaussians with opacity
≥ ``surface_opacity``, averaged per voxel; their colour is the view-averaged colour.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..cameras import Camera, pixels_in_image
from ..errors import TesseraError
from ..gaussians import Gaussians


MASK_SIDE = 256  # photos' alpha masks are judged at most this many pixels wide or high


@dataclass
class CleanConfig:
    min_opacity: float = 0.05
    min_views: int = 2
    max_scale: float = 0.1  # × robust diagonal
    outlier_mad: float = 3.0
    # = min_opacity: every Gaussian cleaning keeps is surface (and spans the robust box).
    # A thin part trained at a low resolution is held by faint Gaussians (a datagen
    # bicycle's sub-pixel tubes at 96 px: median opacity 0.03 before cleaning, 0.07 after);
    # a cut at 0.3 left 9–28 coarse surface points of a bicycle, too few to register, and
    # a box that missed most of it (diagonal 0.5–1.4 against the mesh's 2.1)
    surface_opacity: float = 0.05


@dataclass
class Field:
    path: Path  # the file the Gaussians came from
    gaussians: Gaussians  # cleaned
    frames: list | None  # the scene frames (core.io.transforms.Frame) of a trained output folder
    removed: dict = field(default_factory=dict)  # step → count

    @property
    def cameras(self) -> list[Camera] | None:
        """The training cameras."""
        return [f.camera for f in self.frames or () if f.split == "train"] or None

    def robust_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The robust box of the surface: the Gaussians of opacity ≥ the surface threshold
        (today every Gaussian cleaning kept); the voxel sizes are fractions of its diagonal."""
        g = self.gaussians
        return robust_box(g.means[g.opacities >= CleanConfig.surface_opacity])

    @property
    def diagonal(self) -> float:
        lo, hi = self.robust_box()
        return float(np.linalg.norm(hi - lo))


def robust_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 1st–99th percentile box ``lo [3], hi [3]`` of ``points [N, 3]``."""
    return np.percentile(points, 1, axis=0), np.percentile(points, 99, axis=0)


def field_files(path: Path) -> tuple[Path, list | None]:
    """The Gaussians file of ``path`` (a .ply/.splat/.spz file or a trained output folder) and,
    for a folder, its training frames (refined cameras when it has them)."""
    from ..io.scene import read_scene

    path = Path(path)
    if not path.exists():
        raise TesseraError("does not exist", path)
    if path.is_file():
        return path, None
    ply = path / "gaussians.ply"
    if not ply.is_file():
        raise TesseraError("not a Gaussians file or trained output folder (no gaussians.ply)", path)
    scene = path / "cameras" if (path / "cameras").is_dir() else None
    if scene is None and (path / "config.json").is_file():
        try:
            scene = Path(json.loads((path / "config.json").read_text()).get("scene", ""))
        except (OSError, ValueError, AttributeError):
            scene = None
    if scene is None or not scene.is_dir():
        return ply, None
    try:
        frames = read_scene(scene, load_points=False).frames
    except TesseraError:
        return ply, None  # the scene moved or changed: clean without cameras
    return ply, frames or None


def read_gaussians(path: Path) -> Gaussians:
    from ..io.gaussians_file import read_gaussians_file

    return read_gaussians_file(path)


def load_field(path: str | Path, cfg: CleanConfig = CleanConfig()) -> Field:
    """Read and clean a field; a field with nothing left raises naming the file."""
    file, frames = field_files(Path(path))
    train = [f for f in frames or () if f.split == "train"]
    g = read_gaussians(file)
    if len(g) == 0:
        raise TesseraError("holds no Gaussians", file)
    kept, removed = clean(g, [f.camera for f in train] or None, cfg, train or None)
    if len(kept) < 10 or (kept.opacities >= cfg.surface_opacity).sum() < 10:
        raise TesseraError(f"fewer than 10 Gaussians with opacity ≥ {cfg.surface_opacity} are left after "
                           f"cleaning ({removed}): nothing to register", file)
    return Field(file, kept, frames, removed)


def subset(g: Gaussians, keep: np.ndarray) -> Gaussians:
    return Gaussians(g.means[keep], g.quats[keep], g.log_scales[keep], g.opacity_logits[keep], g.sh[keep])


def seen_by(means: np.ndarray, cameras: list[Camera]) -> np.ndarray:
    """``[N]`` how many cameras see each point (in front, projecting inside the image)."""
    count = np.zeros(len(means), np.int64)
    for cam in cameras:
        count[pixels_in_image(cam.K, cam.cam_from_world, means, cam.width, cam.height)[0]] += 1
    return count


def outside_silhouettes(means: np.ndarray, frames: list) -> np.ndarray | None:
    """``[N]`` whether each point falls on transparent pixels in at least half of the
    photos that see it; None when the photos have no alpha channel."""
    from PIL import Image, ImageFilter

    seen, out = np.zeros(len(means), np.int64), np.zeros(len(means), np.int64)
    for f in frames:
        try:
            with Image.open(f.image_path) as im:
                if "A" not in im.getbands():
                    return None
                # at most MASK_SIDE pixels: any coverage of a reduced pixel counts, then the
                # mask grows by 1 % of the image (thin parts keep their Gaussians)
                k = min(1.0, MASK_SIDE / max(f.camera.width, f.camera.height))
                w, h = max(1, round(f.camera.width * k)), max(1, round(f.camera.height * k))
                a = im.getchannel("A").resize((w, h), Image.BOX).point(lambda x: 255 if x > 0 else 0)
                alpha = np.asarray(a.filter(ImageFilter.MaxFilter(2 * max(1, round(0.01 * max(w, h))) + 1)))
        except OSError:
            return None  # a photo moved or unreadable: no carving rather than a wrong one
        K = np.diag([w / f.camera.width, h / f.camera.height, 1.0]) @ f.camera.K  # at the mask's size
        inside, x, y, _ = pixels_in_image(K, f.camera.cam_from_world, means, w, h)
        seen[inside] += 1
        out[inside[alpha[y, x] < 128]] += 1
    return (seen > 0) & (2 * out >= seen)


def clean(g: Gaussians, cameras: list[Camera] | None, cfg: CleanConfig,
          frames: list | None = None) -> tuple[Gaussians, dict]:
    """The Gaussians of ``g`` kept by the steps of the module doc, and the counts removed."""
    removed = {}

    def drop(name, keep):
        nonlocal g
        removed[name] = int((~keep).sum())
        g = subset(g, keep)

    finite = np.isfinite(g.means).all(1) & np.isfinite(g.log_scales).all(1) & np.isfinite(g.opacity_logits)
    drop("transparent", finite & (g.opacities >= cfg.min_opacity))
    if cameras:
        drop("outside_views", seen_by(g.means.astype(np.float64), cameras) >= min(cfg.min_views, len(cameras)))
    if frames:
        outside = outside_silhouettes(g.means.astype(np.float64), frames)
        if outside is not None:
            drop("outside_silhouettes", ~outside)
    if len(g) > 8:
        lo, hi = robust_box(g.means)
        drop("large", g.scales.max(1) <= cfg.max_scale * np.linalg.norm(hi - lo))
    if len(g) > 8:
        d = cKDTree(g.means).query(g.means, k=9)[0][:, 1:].mean(1)
        med = np.median(d)
        drop("isolated", d <= med + cfg.outlier_mad * np.median(np.abs(d - med)) / 0.6745)
    return g, removed


def surface_points(g: Gaussians, voxel: float, min_opacity: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Opacity-weighted centres ``[M, 3]`` per voxel of the Gaussians with opacity ≥
    ``min_opacity``, their mean colour ``[M, 3]`` and summed opacity ``[M]``."""
    keep = g.opacities >= min_opacity
    op = g.opacities[keep].astype(np.float64)
    means = g.means[keep].astype(np.float64)
    color = np.clip(g.base_colors[keep].astype(np.float64), 0, 1)
    keys = np.floor(means / voxel).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    m = inv.max() + 1
    w = np.bincount(inv, weights=op, minlength=m)
    pts = np.stack([np.bincount(inv, weights=op * means[:, a], minlength=m) for a in range(3)], 1) / w[:, None]
    col = np.stack([np.bincount(inv, weights=op * color[:, a], minlength=m) for a in range(3)], 1) / w[:, None]
    return pts, col, w

