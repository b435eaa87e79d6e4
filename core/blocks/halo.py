"""Halo exchange (``--consensus-halo``): every Gaussian is trained by one block, the one whose
own box holds its mean; every other block whose photos see it renders a held copy.

Consensus of copies (``consensus``) makes the blocks agree on the initial points in the
overlaps, but each block densifies alone, and its photos show more than its enlarged box
(on the 200-photo datagen town the photos of each of 4 blocks see 97 % of the sparse
points, its enlarged box holds 43 %). A block's loss then reads content it does not have,
and it grows Gaussians of its own to make it up, some inside its own box, the part it
keeps. With a halo, as in domain decomposition's ghost cells, a block renders what its
photos see: its own Gaussians, and its neighbours' as they were at the last exchange,
densified ones included.

The halo box of a block (``view_boxes``): the ground-plane box of the sparse points its
photos see, and at least its enlarged box. An exchange, every ``--consensus-interval`` steps
and at the last step:
1. every block's trained rows are assigned to the block whose own box holds their mean
   now (a Gaussian that moved across a cut changes trainer; its Adam state restarts);
2. every block keeps the trained rows it owns, receives the ones that moved into its box,
   and replaces its held rows by every other block's trained rows inside its halo box
   (tagged ``HELD``: Adam leaves them, densification never touches them).
Each trained Gaussian lives in exactly one block, so the merged model is the union of the
blocks' trained rows, with no crop and no consensus state.

Measured (2026-12-23, this 2-core machine, ``benchmarks.blocks``, held-out PSNR; the README
has the rest): on the datagen town (1000 steps) 29.31–29.52 dB on each of 5 seeds, against
24.92–28.90 without consensus on them (a run in six collapses there); a block holds what its
photos see (about 176k Gaussians, 39k–53k trained) and its step costs ~1.8× that of a block
with the enlarged box only. On a nadir strip (600 steps) 0.03–0.37 dB below no consensus:
the held copies lag (an exchange every 1 step instead of 20 closes it) and the photos barely
see across a seam, so there is little to gain.
"""

from __future__ import annotations

import time

import numpy as np
import torch
import torch.distributed as dist

from ..splat import ops
from ..splat.strategy import HELD
from .consensus import flat_shared, unflatten

Box = tuple[np.ndarray, np.ndarray]  # ([2] lo, [2] hi) in ground-plane coordinates


def seen_points(part, cameras, points: np.ndarray) -> list[np.ndarray]:
    """Per block, ``[P]`` bool: the sparse points (``[P, 3]``, world) that its photos
    (``cameras``: the training cameras; ``part.blocks[b].cameras`` index them) hold in front
    of the camera and inside the image."""
    out = []
    for blk in part.blocks:
        seen = np.zeros(len(points), bool)
        for i in blk.cameras:
            seen |= cameras[i].sees(points)
        out.append(seen)
    return out


def view_boxes(part, cameras, points: np.ndarray) -> list[Box]:
    """Per block, the ground-plane box of the sparse points its photos see (``seen_points``),
    grown to hold the enlarged box."""
    q = part.plane_coords(points)
    boxes = []
    for blk, seen in zip(part.blocks, seen_points(part, cameras, points)):
        lo, hi = (q[seen].min(0), q[seen].max(0)) if seen.any() else (blk.lo_big, blk.hi_big)
        boxes.append((np.minimum(lo, blk.lo_big), np.maximum(hi, blk.hi_big)))
    return boxes


def seen_beyond(part, cameras, points: np.ndarray) -> np.ndarray:
    """``[K]``: per block, the share of the sparse points its photos see that lie outside its
    enlarged box: what its loss reads that shared copies would not give it (the datagen town's
    oblique photos 0.555-0.571 with 4 blocks, the nadir strip of ``benchmarks.blocks`` 0.14-0.28)."""
    shares = []
    for blk, seen in zip(part.blocks, seen_points(part, cameras, points)):
        beyond = seen & ~part.in_box(points, blk.lo_big, blk.hi_big)
        shares.append(beyond.sum() / max(int(seen.sum()), 1))
    return np.array(shares, float)


def inside(part, box: Box, points: np.ndarray) -> np.ndarray:
    """``[N]`` bool: the points' (``[N, 3]``, world) ground projections lie in ``box``."""
    return part.in_box(points, *box)


def initial_tags(part, points: np.ndarray, b: int) -> torch.Tensor:
    """``[P_b]`` tags of block ``b``'s initial Gaussians (its points, ``[P_b, 3]``): ``HELD``
    where another block's own box holds the point, else −1 (trained here)."""
    owner = part.owner(points)
    return torch.from_numpy(np.where((owner >= 0) & (owner != b), HELD, -1)).long()


def held_rows(trainer) -> torch.Tensor:
    """``[H]`` rows of the trainer's held copies."""
    return torch.nonzero(trainer.strategy.tags == HELD).squeeze(1)


def _outgoing(part, boxes: list[Box], b: int, trainer) -> tuple[np.ndarray, dict]:
    """Block ``b``'s trained rows: which block owns each now (``[T]``), and the payload the
    others need: the rows that moved out of its box, and those inside another's halo box."""
    p = trainer.params
    rows = torch.nonzero(trainer.strategy.tags != HELD).squeeze(1)
    means = p["means"].detach()[rows].double().numpy()
    owner = part.owner(means)
    owner[owner < 0] = b  # outside every box (only a non-finite mean): stays
    wanted = owner != b
    for c, box in enumerate(boxes):
        if c != b:
            wanted |= inside(part, box, means)
    sel = rows[torch.from_numpy(wanted)]
    return owner, dict(flat=flat_shared({n: t.detach() for n, t in p.items()}, sel).clone(),
                       owner=torch.from_numpy(owner[wanted]), means=torch.from_numpy(means[wanted]))


def exchange(part, boxes: list[Box], trainers: dict, distributed: bool) -> dict:
    """One exchange (module docstring) for this process's ``trainers`` (block -> Trainer);
    distributed, every rank sends its blocks' payloads to every other. Returns the counts per
    block (``blocks``), every block's payload in bytes (``sent_bytes``), the all-gather's
    seconds (``gather_s``) and this process's own work, payloads and rebuilds (``local_s``)."""
    t0 = time.perf_counter()
    owners, payload = {}, {}
    for b, t in trainers.items():
        owners[b], payload[b] = _outgoing(part, boxes, b, t)
    t1 = time.perf_counter()
    if distributed:
        every = [None] * dist.get_world_size()
        dist.all_gather_object(every, payload)
        payload = {b: v for d in every for b, v in d.items()}
    t2 = time.perf_counter()
    counts = {b: _rebuild(part, boxes[b], b, t, owners[b], payload) for b, t in trainers.items()}
    sizes = {c: sum(v.numel() * v.element_size() for v in d.values()) for c, d in sorted(payload.items())}
    return dict(blocks=counts, sent_bytes=sizes, gather_s=t2 - t1, local_s=(t1 - t0) + time.perf_counter() - t2)


@torch.no_grad()
def _rebuild(part, box: Box, b: int, trainer, owner: np.ndarray, payload: dict) -> dict:
    """Block ``b`` keeps its trained rows it still owns, appends the rows that moved into
    its box (trained) and every other block's trained rows in its halo ``box`` (held)."""
    st = trainer.strategy
    trained = torch.nonzero(st.tags != HELD).squeeze(1)
    keep = torch.zeros(len(st.tags), dtype=torch.bool)
    keep[trained[torch.from_numpy(owner == b)]] = True
    moved_in, held = [], []
    for c in sorted(payload):
        d = payload[c]
        own_b = d["owner"] == b
        if c != b:
            moved_in.append(d["flat"][own_b])
        seen = torch.from_numpy(inside(part, box, d["means"].numpy()))
        held.append(d["flat"][~own_b & seen])
    moved_in, held = torch.cat(moved_in), torch.cat(held)
    ops.select(trainer.params, trainer.optimizers, keep)
    new = unflatten(torch.cat([moved_in, held]), trainer.params)
    ops.append(trainer.params, trainer.optimizers, {n: v.to(trainer.params[n].dtype) for n, v in new.items()})
    n_new = len(moved_in) + len(held)
    for k in ("grad2d", "count", "radii"):
        v = getattr(st.state, k)
        setattr(st.state, k, torch.cat([v[keep], torch.zeros(n_new, dtype=v.dtype)]))
    st.tags = torch.cat([st.tags[keep], torch.full((len(moved_in),), -1), torch.full((len(held),), HELD)])
    return dict(trained=int(keep.sum()) + len(moved_in), moved_in=len(moved_in), held=len(held))
