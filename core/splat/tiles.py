"""Tile binning: every visible Gaussian listed in each 16×16 tile its footprint box touches
(of the active tiles, when only some are rendered), each tile's list sorted front to back
by depth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

TILE = 16


@dataclass
class TileBins:
    ids: Tensor  # [M] int64 Gaussian index of each (tile, Gaussian) entry, by tile then depth
    offsets: Tensor  # [T + 1] int64: tile t's entries are ids[offsets[t]:offsets[t + 1]]
    tiles_x: int
    tiles_y: int
    tile: int
    # compiled binning only: visible Gaussians front to back [V], and per Gaussian its
    # entries ``slots[starts[j]:starts[j + 1]]`` (``starts [V + 1]``, ``slots [M]``)
    order: np.ndarray | None = None
    starts: np.ndarray | None = None
    slots: np.ndarray | None = None

    @property
    def num_tiles(self) -> int:
        return self.tiles_x * self.tiles_y


def tile_grid(width: int, height: int, tile: int = TILE) -> tuple[int, int]:
    """(tiles_y, tiles_x): the tiles of a ``width`` × ``height`` image."""
    return (height + tile - 1) // tile, (width + tile - 1) // tile


def tile_pixels(tiles: Tensor, width: int, height: int, tile: int = TILE) -> Tensor:
    """``[H, W]`` bool: the pixels of ``tiles [tiles_y, tiles_x]`` (bool)."""
    return tiles.bool().repeat_interleave(tile, 0).repeat_interleave(tile, 1)[:height, :width]


def check_active(active, width: int, height: int, tile: int = TILE) -> None:
    """``ValueError`` unless ``active`` is None or ``[tiles_y, tiles_x]`` of this image."""
    expected = tile_grid(width, height, tile)
    if active is not None and tuple(active.shape) != expected:
        raise ValueError(f"tiles.shape={tuple(active.shape)}, expected {expected} ({width}×{height} in tiles of {tile})")


@torch.no_grad()
def bin_gaussians(means2d: Tensor, radii: Tensor, depths: Tensor, width: int, height: int,
                  tile: int = TILE, compiled: bool = True, active: Tensor | None = None) -> TileBins:
    """Bin Gaussians with ``radii [N, 2] > 0`` into tiles; sort each tile's list by depth.

    ``active [tiles_y, tiles_x]`` bool: only these tiles get lists (None: all), so the
    others are composited as background and cost nothing.
    ``compiled`` uses the numba counting sort; otherwise plain torch (the reference).
    """
    check_active(active, width, height, tile)
    tiles_y, tiles_x = tile_grid(width, height, tile)
    on = torch.ones(tiles_y * tiles_x, dtype=torch.bool) if active is None else active.reshape(-1).bool().cpu()
    if compiled:
        return _bin_compiled(means2d, radii, depths, width, height, tile, tiles_x, tiles_y, on)
    vis = torch.nonzero((radii > 0).all(-1)).squeeze(1)
    vis = vis[torch.argsort(depths[vis], stable=True)]  # front to back
    m, r = means2d[vis].double(), radii[vis].double()
    x0 = torch.clamp(torch.floor((m[:, 0] - r[:, 0]) / tile), 0, tiles_x).long()
    x1 = torch.clamp(torch.ceil((m[:, 0] + r[:, 0]) / tile), 0, tiles_x).long()
    y0 = torch.clamp(torch.floor((m[:, 1] - r[:, 1]) / tile), 0, tiles_y).long()
    y1 = torch.clamp(torch.ceil((m[:, 1] + r[:, 1]) / tile), 0, tiles_y).long()
    w = x1 - x0
    counts = w * (y1 - y0)
    entry_of = torch.repeat_interleave(torch.arange(len(vis)), counts)  # [M] index into vis
    first = torch.cumsum(counts, 0) - counts
    local = torch.arange(len(entry_of)) - first[entry_of]
    tile_id = (y0[entry_of] + local // w[entry_of]) * tiles_x + x0[entry_of] + local % w[entry_of]
    keep = on[tile_id]
    entry_of, tile_id = entry_of[keep], tile_id[keep]
    order = torch.argsort(tile_id, stable=True)  # stable: keeps the depth order within a tile
    ids = vis[entry_of[order]]
    offsets = torch.zeros(tiles_x * tiles_y + 1, dtype=torch.long)
    offsets[1:] = torch.cumsum(torch.bincount(tile_id, minlength=tiles_x * tiles_y), 0)
    return TileBins(ids, offsets, tiles_x, tiles_y, tile)


def _bin_compiled(means2d, radii, depths, width, height, tile, tiles_x, tiles_y, on) -> TileBins:
    from .kernels import bin_tiles, depth_order

    d = np.ascontiguousarray(depths.numpy())
    bits, passes = (d.view(np.int32), 3) if d.dtype == np.float32 else (d.astype(np.float64).view(np.int64), 6)
    order = depth_order(radii.numpy(), bits, passes)  # stable, as the reference's argsort
    m, r = means2d.numpy(), radii.numpy()
    ids, offsets, starts, slots = bin_tiles(order, m[:, 0], m[:, 1], r[:, 0], r[:, 1], width, height, tile,
                                       on.numpy())
    return TileBins(torch.from_numpy(ids), torch.from_numpy(offsets), tiles_x, tiles_y, tile, order, starts, slots)
