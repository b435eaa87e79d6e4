"""``rasterize``: Gaussians + pinhole camera(s) → image, alpha, depth and screen-space data.

The public entry point of the splatting engine. On CUDA tensors with gsplat installed it
calls gsplat; on CPU it projects and shades in torch and composites with the backend
chosen (``numba`` kernels by default, ``torch`` reference twin, ``dense`` naive).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .choices import Backend, default_backend
from .composite import composite
from .project import project
from .sh import sh_to_color
from .tiles import TILE, bin_gaussians, check_active, tile_pixels

NEAR, FAR = 0.01, 1e10  # camera-space depth range of visible Gaussians
RADIUS_SIGMA = 3.0  # tile footprint: the box of the 3σ ellipse


@dataclass
class RenderOutput:
    rgb: Tensor  # [H, W, 3] (or [C, H, W, 3] for a batch)
    alpha: Tensor  # [H, W]
    depth: Tensor  # [H, W] expected depth: Σ w z / alpha (0 where alpha = 0)
    means2d: Tensor  # [N, 2] screen positions; .grad holds the view-space gradient after backward
    radii: Tensor  # [N, 2] int footprint half-extent in pixels, 0 where not visible
    visible: Tensor  # [N] bool
    depths: Tensor  # [N] camera-space z of the means


def _check(means, quats, log_scales, opacity_logits, sh):
    n = means.shape[0]
    for name, t, shape in [("means", means, (n, 3)), ("quats", quats, (n, 4)),
                           ("log_scales", log_scales, (n, 3)), ("opacity_logits", opacity_logits, (n,))]:
        if tuple(t.shape) != shape:
            raise ValueError(f"{name}.shape={tuple(t.shape)}, expected {shape}")
    parts = sh if isinstance(sh, tuple) else (sh,)
    for t in parts:
        if t.ndim != 3 or t.shape[0] != n or t.shape[2] != 3:
            raise ValueError(f"sh.shape={tuple(t.shape)}, expected (N, K, 3)")
    if isinstance(sh, tuple) and (len(sh) != 2 or sh[0].shape[1] != 1):
        raise ValueError("sh as a pair must be (DC [N, 1, 3], rest [N, K - 1, 3])")


def _sh_count(sh) -> int:
    return sh[0].shape[1] + sh[1].shape[1] if isinstance(sh, tuple) else sh.shape[1]


def rasterize(means: Tensor, quats: Tensor, log_scales: Tensor, opacity_logits: Tensor, sh: Tensor,
              K: Tensor, cam_from_world: Tensor, width: int, height: int,
              background: Tensor | None = None, sh_degree: int | None = None,
              backend: Backend | str | None = None, tile: int = TILE,
              tiles: Tensor | None = None) -> RenderOutput:
    """Render N Gaussians (``means [N, 3]``, wxyz ``quats [N, 4]``, ``log_scales [N, 3]``,
    ``opacity_logits [N]``, ``sh [N, K, 3]`` or the pair (DC ``[N, 1, 3]``, rest
    ``[N, K − 1, 3]``) as the trainer stores them) through one camera (``K [3, 3]``,
    ``cam_from_world [4, 4]``) or a batch (``[C, 3, 3]``, ``[C, 4, 4]``).

    ``tiles [tiles_y, tiles_x]`` bool (``tile``-pixel tiles, row-major): composite only
    these; the others show the background with alpha and depth 0 and, on the CPU backends,
    cost no compositing (a loss that reads only some pixels need not pay for the rest;
    projection and binning still see every Gaussian; gsplat renders every tile and blanks
    the others). None: every tile."""
    _check(means, quats, log_scales, opacity_logits, sh)
    check_active(tiles, width, height, tile)
    if K.ndim == 3:
        outs = [rasterize(means, quats, log_scales, opacity_logits, sh, k, v, width, height,
                          background, sh_degree, backend, tile, tiles) for k, v in zip(K, cam_from_world)]
        return RenderOutput(*(torch.stack([getattr(o, f) for o in outs]) for f in RenderOutput.__dataclass_fields__))
    if background is None:
        background = torch.zeros(3, dtype=means.dtype)
    degree = sh_degree if sh_degree is not None else int(round(_sh_count(sh) ** 0.5)) - 1
    backend = Backend.of(backend) if backend else (Backend.GSPLAT if means.is_cuda else default_backend())
    if isinstance(sh, tuple) and backend is not Backend.NUMBA:
        sh = torch.cat(sh, dim=1)
    if backend is Backend.GSPLAT:
        out = _rasterize_gsplat(means, quats, log_scales, opacity_logits, sh, K, cam_from_world,
                                width, height, background, degree)
        return out if tiles is None else _background_outside(out, tiles, tile, background)
    means2d, conics, colors, opacities, depths, radii = _screen_space(
        means, quats, log_scales, opacity_logits, sh, K, cam_from_world, width, height, degree, backend)
    if means2d.requires_grad:
        means2d.retain_grad()
    bins = bin_gaussians(means2d.detach(), radii, depths.detach(), width, height, tile,
                         compiled=backend is Backend.NUMBA, active=tiles)
    rgb, alpha, dsum = composite(means2d, conics, colors, opacities, depths, background,
                                 bins, width, height, backend)
    depth = torch.where(alpha > 0, dsum / alpha.clamp(min=1e-10), torch.zeros_like(dsum))
    return RenderOutput(rgb, alpha, depth, means2d, radii, (radii > 0).all(-1), depths)


def _screen_space(means, quats, log_scales, opacity_logits, sh, K, cam_from_world, width, height,
                  degree, backend):
    """(means2d, conics, colors, opacities, depths, radii): fused numba kernel, or torch (the
    numba kernel leaves conics and colours 0 where radii are 0: the compositor reads none)."""
    if backend is Backend.NUMBA:
        from .preprocess import Preprocess

        sh0, sh_rest = sh if isinstance(sh, tuple) else (sh[:, :1], sh[:, 1:])
        return Preprocess.apply(means, quats, log_scales, opacity_logits, sh0, sh_rest, K, cam_from_world,
                                width, height, degree, NEAR, FAR, RADIUS_SIGMA)
    proj = project(means, quats, log_scales, K, cam_from_world, width, height, NEAR, FAR, RADIUS_SIGMA)
    campos = -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
    colors = torch.clamp_min(sh_to_color(degree, means - campos, sh) + 0.5, 0.0)
    return proj.means2d, proj.conics, colors, torch.sigmoid(opacity_logits), proj.depths, proj.radii


def _background_outside(out: RenderOutput, tiles: Tensor, tile: int, background: Tensor) -> RenderOutput:
    """``out`` with the pixels outside ``tiles [tiles_y, tiles_x]`` set as the CPU path leaves
    them (gsplat renders every tile)."""
    h, w = out.alpha.shape
    on = tile_pixels(tiles, w, h, tile).to(out.alpha.device)
    zero = torch.zeros((), dtype=out.alpha.dtype, device=out.alpha.device)
    rgb = torch.where(on[..., None], out.rgb, background.to(out.rgb))
    return RenderOutput(rgb, torch.where(on, out.alpha, zero), torch.where(on, out.depth, zero),
                        out.means2d, out.radii, out.visible, out.depths)


def _rasterize_gsplat(means, quats, log_scales, opacity_logits, sh, K, cam_from_world, width, height,
                      background, degree) -> RenderOutput:
    """gsplat's CUDA rasterizer, same semantics (``packed=False``, expected depth)."""
    import gsplat

    rgbd, alpha, info = gsplat.rasterization(
        means, quats, torch.exp(log_scales), torch.sigmoid(opacity_logits), sh,
        cam_from_world[None], K[None], width, height, sh_degree=degree,
        backgrounds=background[None], render_mode="RGB+ED", packed=False)
    means2d = info["means2d"]
    if means2d.requires_grad:
        means2d.retain_grad()
    radii = info["radii"][0]
    radii = radii if radii.ndim == 2 else radii[:, None].expand(-1, 2)
    return RenderOutput(rgbd[0, ..., :3], alpha[0, ..., 0], rgbd[0, ..., 3], means2d[0], radii,
                        (radii > 0).all(-1), info["depths"][0])
