"""Split a scene into overlapping blocks on its ground plane (DOGS, NeurIPS 2024).

1. Up direction: the mean of the cameras' up vectors (−y of an OpenCV camera) for upright
   captures; when the cameras mostly look the same way (an aerial survey: nadir or
   oblique, their up vectors horizontal and arbitrary) the opposite of the mean viewing
   direction. The ground plane is spanned by two axes orthogonal to it, oriented by PCA
   of the points.
2. An oriented box on robust percentiles of the projected points, split recursively
   along its longer side at the quantile that balances point counts, into K blocks.
3. Each block's box is enlarged by ``overlap`` (a ratio of its size) on every side; a
   block gets the points inside its enlarged box.
4. Cameras go where their content is (VastGaussian's visibility-based selection, on sparse
   points instead of projected box areas): a camera trains a block when at least
   ``min_view_share`` of the points it sees lie in the block's original box, and always
   trains the block holding most of them. On a 200-photo aerial town at 4 blocks the older
   rule (a camera that sees 5 % of the block's points) gave each block 131–138 of the 175
   training views; this one 73–82, each point still seen by a median 43–47 of them (49 of
   all 175). At a share of 0.25 (VastGaussian's area threshold; 66–74 views) cameras on
   the cut of a 2-block strip were too few for blockwise pose refinement to agree on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cameras import Camera
from ..errors import TesseraError


@dataclass
class Block:
    index: int
    lo: np.ndarray  # [2] ground-plane box corner (plane coordinates), the original box
    hi: np.ndarray  # [2]
    lo_big: np.ndarray  # [2] enlarged box
    hi_big: np.ndarray  # [2]
    points: np.ndarray  # [P_b] indices of the scene points inside the enlarged box
    cameras: np.ndarray  # [C_b] indices of the cameras assigned to the block


@dataclass
class Partition:
    plane_from_world: np.ndarray  # [2, 3] rows: the two ground-plane axes (world → plane)
    up: np.ndarray  # [3] unit up vector
    origin: np.ndarray  # [3] a point of the plane
    blocks: list[Block]

    def plane_coords(self, points: np.ndarray) -> np.ndarray:
        """Ground-plane coordinates ``[N, 2]`` of world points ``[N, 3]``."""
        return (points - self.origin) @ self.plane_from_world.T

    def inside(self, points: np.ndarray, b: int, enlarged: bool) -> np.ndarray:
        """[N] bool: the points' ground projections lie in block ``b``'s (enlarged) box."""
        blk = self.blocks[b]
        return self.in_box(points, *((blk.lo_big, blk.hi_big) if enlarged else (blk.lo, blk.hi)))

    def in_box(self, points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """[N] bool: the points' ground projections lie in the box ``lo``–``hi`` ([2] each)."""
        q = self.plane_coords(points)
        return np.all((q >= lo) & (q <= hi), axis=1)

    def owner(self, points: np.ndarray) -> np.ndarray:
        """[N] the block whose original box holds each point (a point on a cut goes to the
        first block; −1 outside every box)."""
        owner = np.full(len(points), -1)
        for blk in reversed(self.blocks):
            owner[self.inside(points, blk.index, enlarged=False)] = blk.index
        return owner


def ground_frame(cameras: list[Camera], points: np.ndarray):
    """(plane_from_world [2, 3], up [3], origin [3]) from camera up vectors and points."""
    view = np.array([c.world_from_cam[:3, 2] for c in cameras]).mean(axis=0)
    if np.linalg.norm(view) > 0.8:  # cameras share a viewing direction: aerial
        up = -view
    else:
        up = np.array([-c.world_from_cam[:3, 1] for c in cameras]).mean(axis=0)
    if np.linalg.norm(up) < 1e-6:
        raise TesseraError("cameras disagree on the up direction: cannot find the ground plane")
    up /= np.linalg.norm(up)
    origin = np.median(points, axis=0)
    flat = (points - origin) - np.outer((points - origin) @ up, up)
    _, _, vt = np.linalg.svd(flat - flat.mean(0), full_matrices=False)
    e1 = vt[0] - (vt[0] @ up) * up
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    return np.stack([e1, e2]), up, origin


def _split(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, k: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes of ``k`` blocks of ``q [N, 2]``: recursive cuts along the longer side, each at
    the quantile that gives the two halves point counts in proportion k₁ : k₂."""
    if k == 1:
        return [(lo, hi)]
    axis = int(np.argmax(hi - lo))
    k1 = k // 2
    inside = q[np.all((q >= lo) & (q <= hi), axis=1)]
    cut = np.quantile(inside[:, axis], k1 / k) if len(inside) else (lo[axis] + hi[axis]) / 2
    hi1, lo2 = hi.copy(), lo.copy()
    hi1[axis] = lo2[axis] = cut
    return _split(q, lo, hi1, k1) + _split(q, lo2, hi, k - k1)


def partition(cameras: list[Camera], points: np.ndarray, k: int, overlap: float = 0.2,
              min_view_share: float = 0.2, grid: tuple[int, int] | None = None) -> Partition:
    """Split into ``k`` blocks (or an ``mx × my`` ``grid``) with enlarged boxes, cameras, points."""
    if len(points) < 4 * k:
        raise TesseraError(f"{len(points)} sparse points cannot be split into {k} blocks")
    plane, up, origin = ground_frame(cameras, points)
    q = (points - origin) @ plane.T
    lo, hi = np.percentile(q, 1, axis=0), np.percentile(q, 99, axis=0)
    boxes = _grid(lo, hi, *grid) if grid else _split(q, lo, hi, k)
    blocks = []
    for i, (b_lo, b_hi) in enumerate(boxes):
        pad = overlap * (b_hi - b_lo)
        # outer sides are open: only the cuts between blocks bound them (percentiles just
        # shape the cuts), so nothing beyond the extreme points is ever cropped away
        b_lo = np.where(np.isclose(b_lo, lo), -np.inf, b_lo)
        b_hi = np.where(np.isclose(b_hi, hi), np.inf, b_hi)
        lo_big, hi_big = b_lo - pad, b_hi + pad
        pts = np.nonzero(np.all((q >= lo_big) & (q <= hi_big), axis=1))[0]
        blocks.append(Block(i, b_lo, b_hi, lo_big, hi_big, pts, np.zeros(0, np.int64)))
    part = Partition(plane, up, origin, blocks)
    assign = _assign_cameras(cameras, points, part.owner(points), len(blocks), min_view_share)
    for blk in blocks:
        blk.cameras = np.nonzero(assign[:, blk.index])[0]
    return part


def _grid(lo, hi, mx: int, my: int):
    xs, ys = np.linspace(lo[0], hi[0], mx + 1), np.linspace(lo[1], hi[1], my + 1)
    return [(np.array([xs[i], ys[j]]), np.array([xs[i + 1], ys[j + 1]])) for j in range(my) for i in range(mx)]


def _assign_cameras(cameras: list[Camera], points: np.ndarray, owner: np.ndarray, k: int,
                    min_view_share: float) -> np.ndarray:
    """``[C, K]`` bool: camera c trains block b when ≥ ``min_view_share`` of the points in
    its image are owned by b (``owner [P]``: the block whose original box holds the point,
    −1 for none), and always the block owning most of them; a camera seeing none trains none."""
    counts = np.zeros((len(cameras), k), np.int64)  # [C, K] points each camera sees, by owner block
    for i, c in enumerate(cameras):
        counts[i] = np.bincount(owner[c.sees(points) & (owner >= 0)], minlength=k)
    total = counts.sum(1, keepdims=True)
    assign = (counts >= min_view_share * total) & (total > 0)
    seeing = np.nonzero(total[:, 0] > 0)[0]
    assign[seeing, counts[seeing].argmax(1)] = True
    for b in np.nonzero(assign.sum(0) < 2)[0]:  # content spread evenly (cameras that see it all): the
        assign[:, b] |= counts[:, b] >= 0.5 * counts[:, b].max()  # cameras seeing most of the block
    assign &= counts > 0
    return assign
