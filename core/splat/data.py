"""Training views from a scene folder: images as tensors, cameras at the chosen downscale."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..cameras import Camera
from ..errors import TesseraError
from ..io.scene import Scene
from ..io.transforms import Frame


@dataclass
class View:
    name: str
    camera: Camera  # at the training resolution
    image: torch.Tensor  # [H, W, 3] float32 in [0, 1], composited on the background
    alpha: torch.Tensor | None  # [H, W] when the image had an alpha channel
    frame: Frame | None = None  # the scene's frame (full-resolution camera, image path)
    mask: torch.Tensor | None = None  # [H, W] bool: the pixels the loss reads (None: all)
    tiles: torch.Tensor | None = None  # [tiles_y, tiles_x] bool: the tiles (splat.tiles.TILE px) a training
    # step renders (None: all); they must hold the mask and the pixels its loss reads (blocks.regions)

    @property
    def K(self) -> torch.Tensor:
        return torch.tensor(self.camera.K, dtype=torch.float32)

    @property
    def cam_from_world(self) -> torch.Tensor:
        return torch.tensor(self.camera.cam_from_world, dtype=torch.float32)


def has_alpha_mode(im) -> bool:
    """Whether a PIL image carries transparency: an alpha band, or a palette with one."""
    return im.mode in ("RGBA", "LA") or (im.mode == "P" and "transparency" in im.info)


def photo_has_alpha(path) -> bool:
    """``has_alpha_mode`` of the photo at ``path``, reading its header only."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return has_alpha_mode(im)
    except (OSError, UnidentifiedImageError) as e:
        raise TesseraError(f"cannot read image: {e}", path) from None


def load_image(path, size: tuple[int, int], background: np.ndarray,
               declared: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """RGB float [H, W, 3] resized to ``size`` (W, H), RGBA composited on ``background``;
    ``declared``: the (W, H) the scene file gives the image, which it must have."""
    from PIL import Image, UnidentifiedImageError

    try:
        im = Image.open(path)
        im.load()
    except (OSError, UnidentifiedImageError) as e:
        raise TesseraError(f"cannot read image: {e}", path) from None
    if declared is not None and im.size != tuple(declared):
        raise TesseraError(f"image is {im.size[0]}x{im.size[1]} but its camera declares "
                           f"{declared[0]}x{declared[1]} (it would be stretched)", path)
    im = im.convert("RGBA") if has_alpha_mode(im) else im.convert("RGB")
    if im.size != tuple(size):
        im = im.resize(size, Image.LANCZOS)
    a = np.asarray(im, dtype=np.float32) / 255.0
    if a.shape[2] == 4:
        rgb, alpha = a[..., :3], a[..., 3]
        return rgb * alpha[..., None] + background * (1 - alpha[..., None]), alpha
    return a, None


def load_views(scene: Scene, downscale: float, background: np.ndarray, frames=None) -> list[View]:
    """Views of ``frames`` (default: all the scene's frames)."""
    frames = frames if frames is not None else scene.frames
    views = []
    for f in frames:
        cam = f.camera.scaled(1.0 / downscale) if downscale != 1 else f.camera
        if cam.has_distortion:
            raise TesseraError("distorted camera: undistort the images first (the SfM step does)", f.image_path)
        rgb, alpha = load_image(f.image_path, (cam.width, cam.height), background,
                                (f.camera.width, f.camera.height))
        views.append(View(f.image_path.stem, cam, torch.from_numpy(rgb),
                          None if alpha is None else torch.from_numpy(alpha), f))
    return views


def split_train_test(scene: Scene, test_every: int = 8):
    """(train frames, test frames): the scene's own test split, or every ``test_every``-th frame."""
    test = scene.split("test")
    if test:
        return [f for f in scene.frames if f.split == "train"], test
    frames = scene.frames
    return ([f for i, f in enumerate(frames) if i % test_every != 0],
            [f for i, f in enumerate(frames) if i % test_every == 0])


def scene_extent(cameras: list[Camera]) -> float:
    """The reference's scene scale: 1.1 × the largest camera distance from their centroid."""
    c = np.array([cam.center for cam in cameras])
    return float(1.1 * np.linalg.norm(c - c.mean(0), axis=1).max()) or 1.0
