"""The compiled Gaussian blur of SSIM against grouped convolutions (its plain-torch twin)."""

import pytest
import torch

from core.splat.loss import blur, photometric_loss, ssim


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-12), (torch.float32, 1e-6)])
def test_compiled_blur_matches_convolution(dtype, tol):
    maps = torch.rand(5, 23, 17, dtype=dtype, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(blur(maps, compiled=True), blur(maps, compiled=False), rtol=0, atol=tol)


def test_compiled_blur_gradient():
    maps = torch.rand(2, 13, 9, dtype=torch.float64, generator=torch.Generator().manual_seed(1), requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: blur(t, compiled=True), (maps,))


def test_ssim_compiled_equals_convolution_and_gradients_agree():
    gen = torch.Generator().manual_seed(2)
    target = torch.rand(30, 20, 3, generator=gen)
    render = (target + 0.1 * torch.randn(30, 20, 3, generator=gen)).clamp(0, 1)
    grads = []
    for compiled in (True, False):
        r = render.clone().requires_grad_(True)
        s = ssim(r, target, compiled=compiled)
        s.backward()
        grads.append((float(s.detach()), r.grad))
    assert grads[0][0] == pytest.approx(grads[1][0], abs=1e-6)
    torch.testing.assert_close(grads[0][1], grads[1][1], rtol=1e-4, atol=1e-7)
    assert float(ssim(target, target)) == pytest.approx(1.0, abs=1e-6) and grads[0][0] < 0.97  # noise lowers it
    assert float(photometric_loss(target, target)) == pytest.approx(0.0, abs=1e-6)


def ssim_map(a, b):
    """SSIM map [3, H, W] written out: 11-tap Gaussian window (σ 1.5), zero padding, one 2D conv."""
    x = torch.arange(11, dtype=torch.float64) - 5
    g = torch.exp(-x**2 / (2 * 1.5**2))
    w = (g[:, None] * g[None, :]) / g.sum() ** 2
    conv = lambda m: torch.nn.functional.conv2d(m[:, None].double(), w[None, None], padding=5)[:, 0]  # noqa: E731
    x, y = a.permute(2, 0, 1).double(), b.permute(2, 0, 1).double()
    mx, my = conv(x), conv(y)
    sxx, syy, sxy = conv(x * x) - mx**2, conv(y * y) - my**2, conv(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx**2 + my**2 + c1) * (sxx + syy + c2))


def test_masked_loss_reads_only_the_masked_pixels_and_the_ssim_windows_around_them():
    gen = torch.Generator().manual_seed(3)
    target = torch.rand(40, 48, 3, generator=gen)
    render = torch.rand(40, 48, 3, generator=gen)
    mask = torch.zeros(40, 48, dtype=torch.bool)
    mask[8:24, 10:30] = True
    full = torch.ones_like(mask)
    assert float(photometric_loss(render, target, mask=full)) == pytest.approx(float(photometric_loss(render, target)))
    # brute force: L1 mean over the masked pixels; the SSIM map, built here, averaged there
    r = render.clone().requires_grad_(True)
    loss = photometric_loss(r, target, 0.2, mask)
    l1 = (render - target).abs()[mask].mean()
    s_masked = ssim_map(render, target)[:, mask].mean()
    assert float(loss.detach()) == pytest.approx(float(0.8 * l1 + 0.2 * (1 - s_masked)), rel=1e-5)
    assert float(ssim(render, target)) == pytest.approx(float(ssim_map(render, target).mean()), rel=1e-5)
    loss.backward()
    far = torch.ones_like(mask)
    far[8 - 5:24 + 5, 10 - 5:30 + 5] = False  # beyond the 11 × 11 SSIM window of any masked pixel
    assert r.grad[far].abs().max() == 0 and r.grad[mask].abs().min() > 0
    changed = render.clone()
    changed[far] = 0.5  # pixels the loss does not read
    assert float(photometric_loss(changed, target, 0.2, mask)) == pytest.approx(float(loss.detach()), rel=1e-6)
    nothing = photometric_loss(r, target, 0.2, torch.zeros_like(mask))  # no pixel of the block: no loss, no NaN
    assert float(nothing.detach()) == 0.0
