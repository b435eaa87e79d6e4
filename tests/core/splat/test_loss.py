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
