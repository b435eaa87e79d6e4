"""Photometric losses and metrics: L1, SSIM (11×11 Gaussian window, σ = 1.5), PSNR."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F


SSIM_SIZE = 11  # side of the SSIM window in pixels


def _window(size: int = SSIM_SIZE, sigma: float = 1.5, dtype=torch.float32) -> torch.Tensor:
    x = torch.arange(size, dtype=dtype) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = g / g.sum()
    return g


class _Blur(torch.autograd.Function):
    """Separable Gaussian blur of ``[C, H, W]`` (zero padded) by the compiled kernel; the
    blur is self-adjoint (symmetric window), so backward blurs the gradient."""

    @staticmethod
    def forward(ctx, maps, g):
        ctx.g = g
        return torch.from_numpy(_blur_numpy(maps.detach().contiguous().numpy(), g))

    @staticmethod
    def backward(ctx, grad):
        return torch.from_numpy(_blur_numpy(grad.contiguous().numpy(), ctx.g)), None


def _blur_numpy(maps, g):
    from .kernels import blur

    tmp, out = np.empty_like(maps), np.empty_like(maps)
    blur(maps, g.astype(maps.dtype), tmp, out)
    return out


def _compiled_available(t: torch.Tensor) -> bool:
    from .choices import Backend, default_backend

    return not t.is_cuda and default_backend() is Backend.NUMBA


def blur(maps: torch.Tensor, size: int = 11, sigma: float = 1.5, compiled: bool | None = None) -> torch.Tensor:
    """Gaussian blur (σ, window ``size``, zero padding) of each map of ``maps [C, H, W]``:
    the numba kernel on CPU (``compiled``), else two grouped convolutions."""
    g = _window(size, sigma, maps.dtype)
    if compiled is None:
        compiled = _compiled_available(maps)
    if compiled:
        return _Blur.apply(maps, g.numpy())
    c, g = maps.shape[0], g.to(maps.device)
    kx = g.view(1, 1, 1, size).expand(c, 1, 1, size).contiguous()
    ky = g.view(1, 1, size, 1).expand(c, 1, size, 1).contiguous()
    return F.conv2d(F.conv2d(maps[None], kx, padding=(0, size // 2), groups=c), ky,
                    padding=(size // 2, 0), groups=c)[0]


def ssim(a: torch.Tensor, b: torch.Tensor, size: int = SSIM_SIZE, sigma: float = 1.5,
         compiled: bool | None = None, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean SSIM of images ``[H, W, 3]`` in [0, 1] (zero padding, as the 3DGS reference);
    with ``mask [H, W]`` (bool) the mean over the masked pixels' SSIM map."""
    x, y = a.permute(2, 0, 1), b.permute(2, 0, 1)  # [3, H, W]
    # maps of the render (differentiated) and of the target apart: the target's need no backward
    mu_x, exx, exy = blur(torch.cat([x, x * x, x * y]), size, sigma, compiled).chunk(3)
    mu_y, eyy = blur(torch.cat([y, y * y]), size, sigma, compiled).chunk(2)
    sxx = exx - mu_x**2
    syy = eyy - mu_y**2
    sxy = exy - mu_x * mu_y
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))
    return s.mean() if mask is None else s[:, mask].mean()


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = float(torch.mean((a - b) ** 2))
    return float("inf") if mse == 0 else -10.0 * math.log10(mse)


def photometric_loss(render: torch.Tensor, target: torch.Tensor, ssim_weight: float = 0.2,
                     mask: torch.Tensor | None = None) -> torch.Tensor:
    """The reference loss: (1 − λ)·L1 + λ·(1 − SSIM), λ = 0.2; with ``mask [H, W]`` (bool)
    both terms are means over the masked pixels only (SSIM windows still read the pixels
    around them)."""
    if mask is not None and not bool(mask.any()):
        return (render * 0).sum()  # nothing to learn from (keeps the graph)
    diff = (render - target).abs()
    l1 = diff.mean() if mask is None else diff[mask].mean()
    return (1 - ssim_weight) * l1 + ssim_weight * (1 - ssim(render, target, mask=mask))
