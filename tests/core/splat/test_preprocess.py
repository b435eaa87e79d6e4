"""The fused numba preprocessing and binning against their plain-torch twins."""

import numpy as np
import pytest
import torch

from core.splat.preprocess import Preprocess
from core.splat.project import project
from core.splat.sh import sh_to_color
from core.splat.tiles import bin_gaussians
from tests.core.splat.conftest import camera, scene_tensors


def torch_twin(params, K, V, w, h, degree):
    means, quats, log_scales, logits, sh = params
    pr = project(means, quats, log_scales, K, V, w, h)
    campos = -V[:3, :3].T @ V[:3, 3]
    colors = torch.clamp_min(sh_to_color(degree, means - campos, sh) + 0.5, 0)
    return [pr.means2d, pr.conics, colors, torch.sigmoid(logits), pr.depths], pr.radii


@pytest.mark.parametrize("degree, stored, unseen", [(0, 0, False), (1, 1, False), (2, 2, False), (3, 3, False),
                                                   (1, 3, False), (2, 2, True)])
def test_preprocess_matches_torch(degree, stored, unseen):
    """(1, 3): degree-3 coefficients stored, degree 1 active, as while the trainer ramps up.
    ``unseen``: no gradient reaches a third of the Gaussians (as those a photo does not show),
    which the numba backward skips; their gradients must still be the twin's zeros."""
    params = scene_tensors(n=300, degree=stored, seed=degree, extent=2.0)  # some culled, some clamped
    K, V = camera(40, 32)
    gen = torch.Generator().manual_seed(5)
    results = []
    for impl in ("torch", "numba"):
        for p in params:
            p.grad = None
        if impl == "torch":
            outs, radii = torch_twin(params, K, V, 40, 32, degree)
        else:
            sh = params[4]  # DC and rest passed apart, as the trainer stores them
            *outs, radii = Preprocess.apply(*params[:4], sh[:, :1], sh[:, 1:], K, V, 40, 32, degree, 0.01, 1e10, 3.0)
        vis = (radii > 0).all(-1)
        gen.manual_seed(5)
        ups = [torch.randn(o.shape, generator=gen, dtype=o.dtype) for o in outs]
        if unseen:
            ups = [u * (torch.arange(len(u)) % 3 != 0).reshape(-1, *[1] * (u.ndim - 1)) for u in ups]
        # means2d, conics and colours are only defined (and used) for visible Gaussians
        loss = sum((o * u)[vis].sum() for o, u in zip(outs[:3], ups[:3]))
        loss = loss + sum((o * u).sum() for o, u in zip(outs[3:], ups[3:]))
        loss.backward()
        results.append(([o.detach()[vis] for o in outs[:3]] + [o.detach() for o in outs[3:]], radii,
                        [p.grad.clone() for p in params]))
    (o_t, r_t, g_t), (o_n, r_n, g_n) = results
    assert torch.equal(r_t, r_n) and (r_t == 0).any() and (r_t > 0).any()
    if unseen:
        assert all((g[::3] == 0).all() and (g[1::3] != 0).any() for g in g_t)
    for a, b in zip(o_t + g_t, o_n + g_n):
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_gaussians_just_outside_the_picture_are_kept_when_their_footprint_reaches_in(dtype):
    """The numba forward skips the covariance of Gaussians whose box surely misses the image
    (a bound from the largest scale, tight for isotropic ones); centres off the picture whose
    3σ reach into it must keep the twin's radii, many of them within a pixel of the edge, and
    the cull must fire for most of those that miss."""
    K, V = camera(40, 32, dtype=dtype)
    R, t = V[:3, :3].double(), V[:3, 3].double()
    rng = np.random.default_rng(7)
    n = 20000
    z = rng.uniform(2.0, 3.0, n)  # camera-frame centres up to a picture's size off each edge
    uv = rng.uniform([-40, -32], [80, 64], (n, 2))
    (fx, fy), (cx, cy) = K.diagonal()[:2].tolist(), K[:2, 2].tolist()
    cam = np.stack([(uv[:, 0] - cx) * z / fx, (uv[:, 1] - cy) * z / fy, z], 1)
    params = scene_tensors(n=n, degree=1, seed=7, dtype=dtype, log_scale=(-4.0, -1.0))
    with torch.no_grad():
        params[0].copy_((torch.tensor(cam) - t) @ R)  # world = Rᵀ (p − t), row-wise
        iso = torch.arange(n) % 2 == 0  # half isotropic: the bound is exact for them
        params[2][iso] = params[2][iso, :1].expand(-1, 3)
    m2d, conics, *_, r_n = Preprocess.apply(*params[:4], params[4][:, :1], params[4][:, 1:], K, V, 40, 32, 1,
                                            0.01, 1e10, 3.0)
    _, r_t = torch_twin(params, K, V, 40, 32, 1)
    assert torch.equal(r_n, r_t)
    seen = (r_t > 0).all(-1)
    u, v, (rx, ry) = m2d[:, 0].detach().double(), m2d[:, 1].detach().double(), r_t.T.double()
    reach = torch.minimum(torch.minimum(u + rx, 40 - u + rx), torch.minimum(v + ry, 32 - v + ry))
    off = torch.tensor((uv[:, 0] < 0) | (uv[:, 0] >= 40) | (uv[:, 1] < 0) | (uv[:, 1] >= 32))
    assert (seen & off & iso & (reach < 1)).sum() >= 20  # isotropic, off the picture, in by under a pixel
    culled = (conics.detach() == 0).all(-1) & ~seen
    assert culled.sum() > 0.8 * (~seen).sum()


@pytest.mark.parametrize("n", [400, 9000])  # one and three parallel blocks (BIN_BLOCK = 4096)
def test_compiled_binning_matches_torch(n):
    params = scene_tensors(n=n, seed=2, extent=1.0)
    K, V = camera(70, 50)
    outs, radii = torch_twin(params, K, V, 70, 50, 1)
    m2d, depths = outs[0].detach(), outs[4].detach()
    a = bin_gaussians(m2d, radii, depths, 70, 50, compiled=False)
    b = bin_gaussians(m2d, radii, depths, 70, 50, compiled=True)
    assert torch.equal(a.offsets, b.offsets) and torch.equal(a.ids, b.ids)
    assert a.num_tiles == 5 * 4 and len(a.ids) > n
    # active tiles: both list exactly the full binning's entries of those tiles, the rest none
    active = torch.zeros(4, 5, dtype=torch.bool)
    active[1:3, 1:4] = True
    active[0, 0] = True
    a2 = bin_gaussians(m2d, radii, depths, 70, 50, compiled=False, active=active)
    b2 = bin_gaussians(m2d, radii, depths, 70, 50, compiled=True, active=active)
    assert torch.equal(a2.offsets, b2.offsets) and torch.equal(a2.ids, b2.ids)
    counts, full_counts = a2.offsets.diff(), a.offsets.diff()
    assert torch.equal(counts, torch.where(active.reshape(-1), full_counts, 0))
    kept = [a.ids[a.offsets[t]:a.offsets[t + 1]] for t in range(20) if active.reshape(-1)[t]]
    assert torch.equal(a2.ids, torch.cat(kept))
    ids = b2.ids.numpy()  # the compiled entry index still points at each Gaussian's own entries
    for j, g in enumerate(b2.order):
        assert (ids[b2.slots[b2.starts[j]:b2.starts[j + 1]]] == g).all()
    assert b2.starts[-1] == len(ids)
    with pytest.raises(ValueError, match="expected \\(4, 5\\)"):
        bin_gaussians(m2d, radii, depths, 70, 50, active=torch.ones(5, 4, dtype=torch.bool))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_depth_order_and_entry_index(dtype):
    """The radix sort equals a stable argsort of the depths (ties included), and each
    Gaussian's slots point at exactly its own entries."""
    params = scene_tensors(n=9000, seed=3, extent=1.0)
    K, V = camera(70, 50)
    outs, radii = torch_twin(params, K, V, 70, 50, 1)
    m2d, depths = outs[0].detach().to(dtype), outs[4].detach().to(dtype)
    depths[:50] = depths[50]  # ties keep index order
    b = bin_gaussians(m2d, radii, depths, 70, 50, compiled=True)
    vis = torch.nonzero((radii > 0).all(-1)).squeeze(1)
    expected = vis[torch.argsort(depths[vis], stable=True)].numpy()
    np.testing.assert_array_equal(b.order, expected)
    assert len(b.order) > 4096  # more than one parallel block of the binning
    ids = b.ids.numpy()
    seen = np.zeros(len(ids), int)
    for j, g in enumerate(b.order):
        slots = b.slots[b.starts[j]:b.starts[j + 1]]
        assert len(slots) > 0 and (ids[slots] == g).all()
        seen[slots] += 1
    assert (seen == 1).all()
