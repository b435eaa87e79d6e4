"""Differentiable tile compositing, front to back, with three interchangeable backends.

- ``numba``: compiled kernels (``kernels.py``), forward and hand-written backward; the
  fast path on CPU.
- ``torch``: the plain-torch reference twin, with the same hand-written backward; tiles
  are processed in chunks so memory stays bounded (nothing dense is kept for autograd).
- ``dense``: naive reference, every tile's [pixels × Gaussians-in-tile] tensors built at
  once and differentiated by autograd; the baseline the benchmarks compare against.

All three take screen-space Gaussians and return ``rgb [H, W, 3]``, ``alpha [H, W]`` and
the alpha-weighted depth sum ``depth_sum [H, W]``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from .choices import Backend
from .tiles import TileBins

ALPHA_MIN, ALPHA_MAX, T_MIN = 1.0 / 255.0, 0.99, 1e-4


def _gather(bins: TileBins, means2d, conics, colors, opacities, depths):
    """Per-entry (tile, Gaussian) copies of the Gaussian attributes, in bin order."""
    ids = bins.ids
    return means2d[ids], conics[ids], colors[ids], opacities[ids], depths[ids]


def _scatter(bins: TileBins, n: int, *entry_grads: Tensor) -> list[Tensor]:
    out = []
    for g in entry_grads:
        full = torch.zeros((n,) + g.shape[1:], dtype=g.dtype)
        out.append(full.index_add_(0, bins.ids, g))
    return out


# --- numba ---------------------------------------------------------------------------------


class _NumbaComposite(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, colors, opacities, depths, bg, bins: TileBins, width, height):
        from . import kernels

        m, c = means2d.detach().numpy(), conics.detach().numpy()
        same = lambda x: x.detach().to(means2d.dtype).contiguous().numpy()  # noqa: E731  (the kernels' one dtype)
        gauss = (m[:, 0].copy(), m[:, 1].copy(), c[:, 0].copy(), c[:, 1].copy(), c[:, 2].copy(), same(opacities))
        args = (bins.offsets.numpy(), bins.ids.numpy(), *gauss, same(colors), same(depths), same(bg), width, height,
                bins.tile, bins.tiles_x, *kernels.constants(width, height, m.dtype.type))
        rgb, T, last, dsum = kernels.empty_outputs(height, width, m.dtype)
        kernels.forward(*args, rgb, T, last, dsum)
        ctx.args, ctx.T, ctx.last, ctx.n, ctx.bins = args, T, last, means2d.shape[0], bins
        return torch.from_numpy(rgb), torch.from_numpy(1.0 - T), torch.from_numpy(dsum)

    @staticmethod
    def backward(ctx, g_rgb, g_alpha, g_dsum):
        from . import kernels

        bins, dt, n = ctx.bins, ctx.args[2].dtype, ctx.n
        entry = np.empty((bins.ids.shape[0], 10), dt)  # zeroed by the kernel, tile by tile
        kernels.backward(*ctx.args, ctx.T, ctx.last, g_rgb.contiguous().numpy().astype(dt, copy=False),
                         g_alpha.contiguous().numpy().astype(dt, copy=False),
                         g_dsum.contiguous().numpy().astype(dt, copy=False),
                         entry[:, 0:2], entry[:, 2:5], entry[:, 5], entry[:, 6:9], entry[:, 9])
        full = [np.zeros((n, 2), dt), np.zeros((n, 3), dt), np.zeros(n, dt), np.zeros((n, 3), dt), np.zeros(n, dt)]
        kernels.gather(bins.order, bins.starts, bins.slots, entry, *full)
        gm, gc, gop, gcol, gdep = (torch.from_numpy(f) for f in full)
        return gm, gc, gcol, gop, gdep, None, None, None, None


# --- plain torch ---------------------------------------------------------------------------


def _chunk_layout(bins: TileBins, tiles: Tensor, width: int, height: int):
    """Padded entry indices [Tc, G] (−1 = padding) and pixel centres [Tc, P, 2] of ``tiles``."""
    starts, ends = bins.offsets[tiles], bins.offsets[tiles + 1]
    g = int((ends - starts).max()) if len(tiles) else 0
    idx = starts[:, None] + torch.arange(g)[None, :]
    idx = torch.where(idx < ends[:, None], idx, torch.full_like(idx, -1))
    t = bins.tile
    ly, lx = torch.meshgrid(torch.arange(t), torch.arange(t), indexing="ij")
    px = (tiles % bins.tiles_x)[:, None] * t + lx.reshape(1, -1)
    py = (tiles // bins.tiles_x)[:, None] * t + ly.reshape(1, -1)
    return idx, px, py


def _alphas(e, idx, px, py):
    """α [Tc, G, P] with the skip rules applied, plus pieces the backward reuses."""
    mean, conic, _, op, _ = e
    safe = idx.clamp(min=0)
    dx = px[:, None, :] + 0.5 - mean[safe, 0][..., None]
    dy = py[:, None, :] + 0.5 - mean[safe, 1][..., None]
    a, b, c = (conic[safe, i][..., None] for i in range(3))
    power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
    G = torch.exp(torch.clamp(power, max=0.0))
    raw = op[safe][..., None] * G
    alpha = torch.clamp(raw, max=ALPHA_MAX)
    keep = (idx[..., None] >= 0) & (power <= 0) & (alpha >= ALPHA_MIN)
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    # a Gaussian that would push T below T_MIN ends the pixel: it and all behind are dropped
    T_incl = torch.cumprod(1 - alpha, dim=1)
    alpha = torch.where(T_incl >= T_MIN, alpha, torch.zeros_like(alpha))
    return alpha, dict(dx=dx, dy=dy, G=G, raw=raw, a=a, b=b, c=c, safe=safe)


def _transmittance(alpha):
    """Exclusive cumulative transmittance T [Tc, G, P] and final T [Tc, P]."""
    T_incl = torch.cumprod(1 - alpha, dim=1)
    T = torch.cat([torch.ones_like(T_incl[:, :1]), T_incl[:, :-1]], dim=1)
    return T, T_incl[:, -1] if alpha.shape[1] else torch.ones(alpha.shape[0], alpha.shape[2], dtype=alpha.dtype)


def _chunk_forward(e, bins, tiles, bg, width, height):
    idx, px, py = _chunk_layout(bins, tiles, width, height)
    alpha, aux = _alphas(e, idx, px, py)
    T, T_final = _transmittance(alpha)
    w = alpha * T  # [Tc, G, P]
    col, dep = e[2][aux["safe"]], e[4][aux["safe"]]  # [Tc, G, 3], [Tc, G]
    rgb = torch.einsum("tgp,tgc->tpc", w, col) + T_final[..., None] * bg
    dsum = torch.einsum("tgp,tg->tp", w, dep)
    return rgb, 1 - T_final, dsum, (idx, px, py, alpha, aux, T, T_final, w, col, dep)


def _to_image(values: Tensor, px: Tensor, py: Tensor, image: Tensor, width: int, height: int):
    """Write per-tile pixel values [Tc, P, ...] into ``image`` [H, W, ...] (clipping borders)."""
    inside = (px < width) & (py < height)
    image[py[inside], px[inside]] = values[inside]


def _from_image(image: Tensor, px: Tensor, py: Tensor, width: int, height: int) -> Tensor:
    inside = (px < width) & (py < height)
    out = torch.zeros(px.shape + image.shape[2:], dtype=image.dtype)
    out[inside] = image[py[inside], px[inside]]
    return out


def _chunks(bins: TileBins, budget: int):
    """Groups of tiles whose padded [tiles × Gaussians × pixels] size stays near ``budget``."""
    counts = (bins.offsets[1:] - bins.offsets[:-1]).tolist()
    group, size = [], 0
    for t, c in enumerate(counts):
        cost = max(c, 1) * bins.tile * bins.tile
        if group and (size + cost) > budget:
            yield torch.tensor(group)
            group, size = [], 0
        group.append(t)
        size += cost
    if group:
        yield torch.tensor(group)


class _TorchComposite(torch.autograd.Function):
    BUDGET = 1 << 22  # elements per chunk tensor

    @staticmethod
    def forward(ctx, means2d, conics, colors, opacities, depths, bg, bins, width, height):
        e = [t.detach() for t in _gather(bins, means2d, conics, colors, opacities, depths)]
        rgb = torch.zeros(height, width, 3, dtype=means2d.dtype)
        alpha = torch.zeros(height, width, dtype=means2d.dtype)
        dsum = torch.zeros(height, width, dtype=means2d.dtype)
        for tiles in _chunks(bins, _TorchComposite.BUDGET):
            r, a, d, state = _chunk_forward(e, bins, tiles, bg.detach(), width, height)
            px, py = state[1], state[2]
            for img, val in ((rgb, r), (alpha, a), (dsum, d)):
                _to_image(val, px, py, img, width, height)
        ctx.save_for_backward(bg)
        ctx.e, ctx.bins, ctx.size, ctx.n = e, bins, (width, height), means2d.shape[0]
        return rgb, alpha, dsum

    @staticmethod
    def backward(ctx, g_rgb, g_alpha, g_dsum):
        (bg,) = ctx.saved_tensors
        e, bins, (width, height) = ctx.e, ctx.bins, ctx.size
        m = bins.ids.shape[0]
        acc = [torch.zeros(m, k, dtype=e[0].dtype) for k in (2, 3, 3, 1, 1)]
        for tiles in _chunks(bins, _TorchComposite.BUDGET):
            for a, g in zip(acc, _chunk_backward(e, bins, tiles, bg, width, height, g_rgb, g_alpha, g_dsum)):
                a += g
        gm, gc, gcol, gop, gdep = _scatter(bins, ctx.n, acc[0], acc[1], acc[2], acc[3][:, 0], acc[4][:, 0])
        return gm, gc, gcol, gop, gdep, None, None, None, None


def _chunk_backward(e, bins, tiles, bg, width, height, g_rgb, g_alpha, g_dsum):
    """Entry gradients [M, ...] contributed by one chunk of tiles (analytic, as the kernel)."""
    _, _, _, (idx, px, py, alpha, aux, T, T_final, w, col, dep) = _chunk_forward(
        e, bins, tiles, bg, width, height)
    gr = _from_image(g_rgb, px, py, width, height)  # [Tc, P, 3]
    ga = _from_image(g_alpha, px, py, width, height)
    gd = _from_image(g_dsum, px, py, width, height)
    own = torch.einsum("tgc,tpc->tgp", col, gr) + dep[..., None] * gd[:, None, :]  # c·g + z·gd
    behind = torch.flip(torch.cumsum(torch.flip(w * own, [1]), 1), [1]) - w * own  # Σ_{j>k}
    one_minus = 1 - alpha
    g_tail = (T_final * (ga - gr @ bg))[:, None, :]
    dL_dalpha = T * own - behind / one_minus + g_tail / one_minus
    live = (alpha > 0) & (aux["raw"] <= ALPHA_MAX)
    dL_dalpha = torch.where(live, dL_dalpha, torch.zeros_like(dL_dalpha))
    dL_dpower = alpha * dL_dalpha
    dx, dy, a, b, c = aux["dx"], aux["dy"], aux["a"], aux["b"], aux["c"]
    per = [torch.stack([(dL_dpower * (a * dx + b * dy)).sum(-1), (dL_dpower * (b * dx + c * dy)).sum(-1)], -1),
           torch.stack([(-0.5 * dL_dpower * dx * dx).sum(-1), (-dL_dpower * dx * dy).sum(-1),
                        (-0.5 * dL_dpower * dy * dy).sum(-1)], -1),
           torch.einsum("tgp,tpc->tgc", w, gr),
           (aux["G"] * dL_dalpha).sum(-1, keepdim=True),
           (w * gd[:, None, :]).sum(-1, keepdim=True)]
    valid = idx >= 0
    out = []
    for p in per:
        full = torch.zeros((bins.ids.shape[0],) + p.shape[2:], dtype=p.dtype)
        out.append(full.index_add_(0, idx[valid], p[valid]))
    return out


# --- naive dense reference --------------------------------------------------------------------


def composite_dense(means2d, conics, colors, opacities, depths, bg, bins, width, height):
    """All tiles at once, differentiated by autograd (memory ~ pixels × Gaussians-per-tile)."""
    e = _gather(bins, means2d, conics, colors, opacities, depths)
    tiles = torch.arange(bins.num_tiles)
    rgb_t, a_t, d_t, (_, px, py, *_rest) = _chunk_forward(e, bins, tiles, bg, width, height)
    inside = (px < width) & (py < height)
    order = torch.argsort((py * width + px)[inside])
    rgb = rgb_t[inside][order].reshape(height, width, 3)
    return rgb, a_t[inside][order].reshape(height, width), d_t[inside][order].reshape(height, width)


def composite(means2d, conics, colors, opacities, depths, bg, bins: TileBins, width: int, height: int,
              backend: Backend | str = Backend.NUMBA):
    """Composite screen-space Gaussians into ``(rgb [H, W, 3], alpha [H, W], depth_sum [H, W])``
    with the ``numba``, ``torch`` or ``dense`` backend."""
    impl = {Backend.NUMBA: _NumbaComposite.apply, Backend.TORCH: _TorchComposite.apply,
            Backend.DENSE: composite_dense}.get(Backend.of(backend))
    if impl is None:
        raise ValueError(f"compositing has no {backend} backend (numba, torch, dense)")
    return impl(means2d, conics, colors, opacities, depths, bg, bins, width, height)
