"""Tiny deterministic splatting scenes."""

import numpy as np
import pytest
import torch

from core.gaussians import Gaussians
from tests.helpers.scenes import look_at


def scene_tensors(n=40, degree=1, seed=0, dtype=torch.float64, extent=0.6, log_scale=(-2.5, -1.5)):
    """Gaussians in a box of half-size ``extent`` around the origin, as leaf tensors."""
    g = Gaussians.random(n, sh_degree=degree, seed=seed, extent=extent)
    rng = np.random.default_rng(seed + 100)
    g.log_scales = rng.uniform(*log_scale, (n, 3)).astype(np.float32)
    arrays = [g.means, g.quats, g.log_scales, g.opacity_logits, g.sh]
    return [torch.tensor(a, dtype=dtype, requires_grad=True) for a in arrays]


def camera(width=40, height=32, eye=(2.5, 1.0, 1.2), dtype=torch.float64):
    K = torch.tensor([[45.0, 0, width / 2 + 1.3], [0, 47.0, height / 2 - 0.7], [0, 0, 1]], dtype=dtype)
    V = torch.tensor(look_at(np.array(eye), np.zeros(3)), dtype=dtype)
    return K, V


@pytest.fixture
def tiny_scene():
    return scene_tensors(), camera()
