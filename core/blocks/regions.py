"""Where a block's own content is in each of its photos: the pixels a block learns from.

A photo of an oblique survey shows more than the block it trains. Learnt whole, the block
also fits its neighbours' content, and where consensus gives the shared Gaussians the
neighbour's values after densification, the block bends its own Gaussians to make up for
them (measured on a 200-photo town with consensus from the end of densification: with
averaging the merged model lost 1.3-1.9 dB against no consensus, with ADMM 0.4 dB). Here each photo's
16×16 tiles are labelled from the sparse points: a tile is the block's when one of the
points nearest the camera in it (within ``DEPTH_BAND`` of the nearest) lies in the block's
own box; a tile without points takes its neighbours' label (and is kept when none has
points). A training step renders the block's tiles and one ring of tiles around them, which
the SSIM windows of the edge pixels read (``rasterize(tiles=...)``: the rest of the photo
costs nothing), and every Gaussian, so the neighbours' Gaussians occlude as they should;
the loss reads the block's tiles only, a mean over them. (Weighing each pixel as in the
whole photo's loss instead, the mean × the mask's share, keeps densification's view-space
gradients on one trainer's scale; measured 2026-12-25 on the wide town of the README, 4
blocks, 1500 steps: 28–32 % fewer Gaussians per block but steps 125–1500 only 11 % faster,
since the per-pixel blend dominates, and 28.82 dB against the mean's 29.06: not kept.)
Shapes: ``tiles [tiles_y, tiles_x]`` bool.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from ..cameras import Camera
from ..splat.data import View
from ..splat.loss import SSIM_SIZE
from ..splat.tiles import TILE, tile_grid, tile_pixels  # TILE: pixels per tile side, the rasterizer's

# the ring of one tile holds what the SSIM windows of the block's edge pixels read
assert SSIM_SIZE // 2 <= TILE
DEPTH_BAND = 0.2  # a point is "in front" in its tile within this fraction of the nearest depth


def _dilate(tiles: np.ndarray) -> np.ndarray:
    """``tiles [H, W]`` bool grown by one tile in the 8 directions."""
    padded = np.pad(tiles, 1)
    h, w = tiles.shape
    return np.any([padded[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)], axis=0)


def block_tiles(camera: Camera, points: np.ndarray, in_block: np.ndarray, tile: int = TILE) -> np.ndarray:
    """``[tiles_y, tiles_x]`` bool: the tiles of ``camera`` that show the block's content
    (``points [P, 3]`` world, ``in_block [P]`` bool: inside the block's own box)."""
    tiles_y, tiles_x = tile_grid(camera.width, camera.height, tile)
    uv, z = camera.project(points)
    seen = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    uv, z, mine = uv[seen], z[seen], in_block[seen]
    t = (uv[:, 1] // tile).astype(np.int64) * tiles_x + (uv[:, 0] // tile).astype(np.int64)
    nearest = np.full(tiles_x * tiles_y, np.inf)
    np.minimum.at(nearest, t, z)
    front = z <= nearest[t] * (1 + DEPTH_BAND)
    has = np.zeros(tiles_x * tiles_y, bool)
    has[t] = True
    ours = np.zeros(tiles_x * tiles_y, bool)
    ours[t[front & mine]] = True
    has, ours = has.reshape(tiles_y, tiles_x), ours.reshape(tiles_y, tiles_x)
    unknown = ~has & ~_dilate(has)  # no points in the tile nor around it
    return _dilate(ours) & ~has | ours | unknown  # a tile without points: its neighbours' label


def pixel_mask(camera: Camera, tiles: np.ndarray, tile: int = TILE) -> torch.Tensor | None:
    """``[H, W]`` bool of the block's ``tiles`` (None: every tile is the block's)."""
    if tiles.all():
        return None
    return tile_pixels(torch.from_numpy(tiles), camera.width, camera.height, tile)


def render_tiles(tiles: np.ndarray) -> torch.Tensor:
    """``[tiles_y, tiles_x]`` bool: what a loss over ``tiles`` must render, one ring more (the
    pixels the SSIM windows of its edge pixels read: half a window, within a tile)."""
    return torch.from_numpy(_dilate(tiles))


def own_pixels(view: View, points: np.ndarray, in_block: np.ndarray) -> View:
    """``view`` whose loss reads only the block's tiles (``block_tiles``) and whose training
    steps render only those and their ring (unchanged where every tile is the block's)."""
    tiles = block_tiles(view.camera, points, in_block)
    if tiles.all():
        return view
    return dataclasses.replace(view, mask=pixel_mask(view.camera, tiles), tiles=render_tiles(tiles))
