"""Projection and SH against gsplat's pure-torch reference implementation (runs on CPU)."""

import pytest
import torch

from core.splat.project import covariance_3d, project
from core.splat.sh import sh_to_color
from tests.core.splat.conftest import camera, scene_tensors

torch_impl = pytest.importorskip("gsplat.cuda._torch_impl")


def test_projection_matches_gsplat():
    means, quats, log_scales, _, _ = scene_tensors(n=500, seed=7, extent=3.0)
    K, V = camera(64, 48)
    ours = project(means, quats, log_scales, K, V, 64, 48, radius_sigma=3.33)  # gsplat's factor
    covars = covariance_3d(quats, log_scales)
    ref_cov = torch_impl._quat_scale_to_covar_preci(quats, torch.exp(log_scales), compute_preci=False)[0]
    torch.testing.assert_close(covars, ref_cov)
    radii, means2d, depths, conics, _ = torch_impl._fully_fused_projection(
        means, ref_cov, V[None], K[None], 64, 48, eps2d=0.3)
    vis = ours.visible
    assert vis.sum() > 100 and (~vis).sum() > 10  # both kinds present
    torch.testing.assert_close(ours.means2d[vis], means2d[0][vis])
    torch.testing.assert_close(ours.depths, depths[0])
    torch.testing.assert_close(ours.conics[vis], conics[0][vis])
    assert torch.equal(ours.radii, radii[0].to(torch.int32))


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_sh_matches_gsplat(degree):
    g = torch.Generator().manual_seed(degree)
    dirs = torch.randn(300, 3, generator=g, dtype=torch.float64)
    coeffs = torch.randn(300, 16, 3, generator=g, dtype=torch.float64)
    ref = torch_impl._spherical_harmonics(degree, dirs, coeffs)
    torch.testing.assert_close(sh_to_color(degree, dirs, coeffs), ref)
