"""Photometric losses and metrics: L1, SSIM (11×11 Gaussian window, σ = 1.5), PSNR."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def _window(size: int = 11, sigma: float = 1.5, dtype=torch.float32) -> torch.Tensor:
    x = torch.arange(size, dtype=dtype) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = g / g.sum()
    return g


def ssim(a: torch.Tensor, b: torch.Tensor, size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """Mean SSIM of images ``[H, W, 3]`` in [0, 1] (zero padding, as the 3DGS reference)."""
    x, y = a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None]  # [1, 3, H, W]
    g = _window(size, sigma, a.dtype)
    c = x.shape[1]
    kx = g.view(1, 1, 1, size).expand(c, 1, 1, size).contiguous()
    ky = g.view(1, 1, size, 1).expand(c, 1, size, 1).contiguous()

    def blur(t):  # separable Gaussian blur, zero padded
        return F.conv2d(F.conv2d(t, kx, padding=(0, size // 2), groups=c), ky, padding=(size // 2, 0), groups=c)

    mu_x, mu_y = blur(x), blur(y)
    sxx = blur(x * x) - mu_x**2
    syy = blur(y * y) - mu_y**2
    sxy = blur(x * y) - mu_x * mu_y
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))
    return s.mean()


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = float(torch.mean((a - b) ** 2))
    return float("inf") if mse == 0 else -10.0 * math.log10(mse)


def photometric_loss(render: torch.Tensor, target: torch.Tensor, ssim_weight: float = 0.2) -> torch.Tensor:
    """The reference loss: (1 − λ)·L1 + λ·(1 − SSIM), λ = 0.2."""
    l1 = (render - target).abs().mean()
    return (1 - ssim_weight) * l1 + ssim_weight * (1 - ssim(render, target))
