"""d loss / d cam_from_world: the numba backward against autograd through the torch twin
and the dense reference, and float64 gradcheck of the render wrt a camera increment."""

import numpy as np
import pytest
import torch

from core.splat.poses import se3_exp
from core.splat.render import rasterize
from tests.core.splat.conftest import camera, scene_tensors


def _loss(params, K, V, w, h, backend, weights):
    out = rasterize(*params, K, V, w, h, background=torch.ones(3, dtype=torch.float64), backend=backend)
    return (out.rgb * weights).sum() + out.alpha.sum() + 0.1 * out.depth.sum()


@pytest.mark.parametrize("degree", [0, 2])
def test_pose_gradient_backends_agree(degree):
    params = scene_tensors(n=200, degree=degree)
    K, V = camera(48, 40)
    weights = torch.rand(40, 48, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    grads = {}
    for backend in ("numba", "torch", "dense"):
        V_ = V.clone().requires_grad_(True)
        _loss(params, K, V_, 48, 40, backend, weights).backward()
        grads[backend] = V_.grad
    assert grads["dense"][:3].abs().sum() > 0 and (grads["dense"][3] == 0).all()
    for backend in ("numba", "torch"):
        np.testing.assert_allclose(grads[backend].numpy(), grads["dense"].numpy(), atol=1e-9, rtol=1e-7)


def test_pose_gradient_is_not_computed_when_not_asked():
    params = scene_tensors(n=20)
    K, V = camera(24, 20)
    out = rasterize(*params, K, V, 24, 20, backend="numba")
    out.rgb.sum().backward()
    assert V.grad is None and params[0].grad is not None


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_gradcheck_wrt_camera_increment(backend):
    """The render as a function of δ in cam_from_world = exp(δ) · V (float64 finite differences)."""
    params = [p.detach() for p in scene_tensors(n=12, degree=2, seed=3, log_scale=(-1.8, -1.2))]
    K, V = camera(20, 18)
    bg = torch.tensor([0.3, 0.3, 0.3], dtype=torch.float64)
    w = torch.rand(18, 20, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)

    def f(delta):
        out = rasterize(*params, K, se3_exp(delta) @ V, 20, 18, bg, backend=backend)
        return (out.rgb * w).sum(), out.alpha.sum(), out.depth.sum()

    delta = torch.tensor([0.01, -0.02, 0.015, 0.02, 0.01, -0.03], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (delta,), eps=1e-6, atol=1e-5, rtol=1e-4)
