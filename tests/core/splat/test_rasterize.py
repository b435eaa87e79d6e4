"""Rasterizer: brute-force compositing reference, backend agreement, gradcheck, semantics."""

import numpy as np
import pytest
import torch

from core.splat.composite import composite
from core.splat.project import project
from core.splat.render import rasterize
from core.splat.sh import sh_to_color
from core.splat.tiles import bin_gaussians
from tests.core.splat.conftest import camera, scene_tensors


def brute_force(means2d, conics, colors, opac, depths, radii, bg, width, height):
    """Every visible Gaussian for every pixel, globally depth-sorted, no tiles (numpy float64)."""
    vis = np.nonzero((radii > 0).all(1))[0]
    order = vis[np.argsort(depths[vis], kind="stable")]
    rgb, alpha_img = np.zeros((height, width, 3)), np.zeros((height, width))
    for y in range(height):
        for x in range(width):
            T, c = 1.0, np.zeros(3)
            for i in order:
                d = np.array([x + 0.5, y + 0.5]) - means2d[i]
                a, b, cc = conics[i]
                power = -0.5 * (a * d[0] ** 2 + cc * d[1] ** 2) - b * d[0] * d[1]
                if power > 0:
                    continue
                al = min(0.99, opac[i] * np.exp(power))
                if al < 1 / 255:
                    continue
                if T * (1 - al) < 1e-4:
                    break
                c += colors[i] * al * T
                T *= 1 - al
            rgb[y, x] = c + T * bg
            alpha_img[y, x] = 1 - T
    return rgb, alpha_img


def screen_space(params, K, V, w, h):
    means, quats, log_scales, op_logits, sh = params
    proj = project(means, quats, log_scales, K, V, w, h)
    campos = -V[:3, :3].T @ V[:3, 3]
    colors = torch.clamp_min(sh_to_color(1, means - campos, sh) + 0.5, 0)
    return proj, colors, torch.sigmoid(op_logits)


@pytest.mark.parametrize("backend", ["numba", "torch", "dense"])
def test_matches_brute_force(backend):
    # 2×2 tiles and large central Gaussians: every visible Gaussian's 3σ box covers every
    # tile, so tiling must change nothing against the brute force
    params = scene_tensors(n=30, log_scale=(-1.6, -1.2), extent=0.15)
    w, h = 32, 30
    K, V = camera(w, h)
    proj, colors, opac = screen_space(params, K, V, w, h)
    bg = torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64)
    bins = bin_gaussians(proj.means2d.detach(), proj.radii, proj.depths.detach(), w, h)
    n_vis = int(proj.visible.sum())
    assert n_vis == 30 and (bins.offsets.diff() == n_vis).all() and bins.num_tiles == 4
    rgb, alpha, _ = composite(proj.means2d, proj.conics, colors, opac, proj.depths, bg, bins, w, h, backend)
    ref_rgb, ref_alpha = brute_force(*(t.detach().numpy() for t in (proj.means2d, proj.conics, colors, opac,
                                                                    proj.depths, proj.radii)),
                                     bg.numpy(), w, h)
    assert ref_alpha.max() > 0.99 and ref_alpha.min() < 0.8  # early termination and edges both occur
    np.testing.assert_allclose(rgb.detach().numpy(), ref_rgb, atol=1e-5)
    np.testing.assert_allclose(alpha.detach().numpy(), ref_alpha, atol=1e-5)


def test_backends_agree_forward_and_backward():
    params = scene_tensors(n=200, degree=2)
    K, V = camera(48, 40)
    weights = torch.rand(40, 48, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    results = {}
    for backend in ("numba", "torch", "dense"):
        for p in params:
            p.grad = None
        out = rasterize(*params, K, V, 48, 40, background=torch.ones(3, dtype=torch.float64), backend=backend)
        ((out.rgb * weights).sum() + out.alpha.sum() + 0.1 * out.depth.sum()).backward()
        results[backend] = [out.rgb, out.alpha, out.depth, out.means2d.grad] + [p.grad for p in params]
    for backend in ("numba", "torch"):
        for a, b in zip(results[backend], results["dense"]):
            np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), atol=1e-10, rtol=1e-8)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_gradcheck(backend):
    params = scene_tensors(n=12, degree=2, seed=3, log_scale=(-1.8, -1.2))
    K, V = camera(20, 18)
    bg = torch.tensor([0.3, 0.3, 0.3], dtype=torch.float64)
    w = torch.rand(18, 20, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)

    def f(means, quats, log_scales, opacity_logits, sh):
        out = rasterize(means, quats, log_scales, opacity_logits, sh, K, V, 20, 18, bg, backend=backend)
        return (out.rgb * w).sum(), out.alpha.sum(), out.depth.sum()

    assert torch.autograd.gradcheck(f, tuple(params), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_semantics_cull_and_alpha_cap():
    means = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 5.0]], dtype=torch.float64)  # 2nd behind the camera
    quats = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=torch.float64)
    log_scales = torch.full((2, 3), -0.5, dtype=torch.float64)
    opacity_logits = torch.full((2,), 20.0, dtype=torch.float64)  # opacity ≈ 1
    sh = torch.zeros(2, 1, 3, dtype=torch.float64)
    # principal point on the centre of pixel (16, 16): the mean lands exactly there
    K = torch.tensor([[20.0, 0, 16.5], [0, 20, 16.5], [0, 0, 1]], dtype=torch.float64)
    V = torch.eye(4, dtype=torch.float64)
    V[2, 3] = 3.0  # camera at z = -3 looking along +z
    means[1, 2] = -4.0  # depth -1: behind the camera, culled
    out = rasterize(means, quats, log_scales, opacity_logits, sh, K, V, 32, 32)
    assert out.visible.tolist() == [True, False]
    assert abs(float(out.alpha[16, 16]) - 0.99) < 1e-9  # α capped at 0.99
    assert abs(float(out.depth[16, 16]) - 3.0) < 0.05
    assert float(out.alpha[0, 0]) < float(out.alpha[16, 16])


def test_batch_of_cameras():
    params = scene_tensors(n=50)
    (K1, V1), (K2, V2) = camera(), camera(eye=(-2.0, 1.5, 0.5))
    batch = rasterize(*params, torch.stack([K1, K2]), torch.stack([V1, V2]), 40, 32)
    single = rasterize(*params, K2, V2, 40, 32)
    assert batch.rgb.shape == (2, 32, 40, 3)
    torch.testing.assert_close(batch.rgb[1], single.rgb)


def test_means2d_gradient_is_exposed():
    params = scene_tensors(n=50)
    out = rasterize(*params, *camera(), 40, 32)
    out.rgb.sum().backward()
    g = out.means2d.grad
    assert g.shape == (50, 2) and torch.isfinite(g).all()
    assert (g[~out.visible] == 0).all() and g[out.visible].abs().sum() > 0


def test_shape_errors():
    params = scene_tensors(n=5)
    params[1] = params[1][:, :3]
    with pytest.raises(ValueError, match=r"quats.shape=\(5, 3\), expected \(5, 4\)"):
        rasterize(*params, *camera(), 40, 32)


def test_backend_names_and_errors():
    """A backend by member or by name renders the same; a wrong name and a backend compositing
    does not have fail naming the choices."""
    from core.splat.choices import Backend

    params = scene_tensors(n=8, seed=2)
    by_name = rasterize(*params, *camera(), 24, 20, backend="torch").rgb
    by_member = rasterize(*params, *camera(), 24, 20, backend=Backend.TORCH).rgb
    assert torch.equal(by_name, by_member) and by_name.abs().sum() > 0
    with pytest.raises(ValueError, match="unknown rasterizer backend 'cuda', expected one of numba, torch, dense"):
        rasterize(*params, *camera(), 24, 20, backend="cuda")
    with pytest.raises(ValueError, match="compositing has no gsplat backend"):
        composite(*[None] * 7, 24, 20, Backend.GSPLAT)


@pytest.mark.parametrize("backend", ["numba", "torch", "dense"])
def test_rendering_some_tiles_equals_the_full_render_there_with_the_same_gradients(backend):
    """``tiles``: those tiles as the full render has them (values and the gradient of a loss
    that reads only them), the rest background at alpha 0, as the full render's reference."""
    params = scene_tensors(n=200, degree=2)
    w, h = 48, 40  # 3 × 3 tiles, the last row and column partial
    K, V = camera(w, h)
    tiles = torch.tensor([[True, False, False], [True, True, False], [False, False, True]])
    on = tiles.repeat_interleave(16, 0).repeat_interleave(16, 1)[:h, :w]
    weights = torch.rand(h, w, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    bg = torch.tensor([0.3, 0.6, 0.9], dtype=torch.float64)
    results = []
    for only in (None, tiles):
        for p in params:
            p.grad = None
        out = rasterize(*params, K, V, w, h, background=bg, backend=backend, tiles=only)
        ((out.rgb * weights)[on].sum() + out.alpha[on].sum() + 0.1 * out.depth[on].sum()).backward()
        results.append((out, [out.means2d.grad] + [p.grad for p in params]))
    (full, full_grads), (part, part_grads) = results
    assert full.alpha[~on].max() > 0.5  # the tiles left out do show Gaussians in the full render
    for a, b in ((full.rgb, part.rgb), (full.alpha, part.alpha), (full.depth, part.depth)):
        torch.testing.assert_close(b[on], a[on], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(part.rgb[~on], bg.expand(int((~on).sum()), 3))
    assert (part.alpha[~on] == 0).all() and (part.depth[~on] == 0).all()
    for a, b in zip(full_grads, part_grads):
        torch.testing.assert_close(b, a, rtol=1e-9, atol=1e-12)


def test_gsplats_blanking_outside_the_tiles_equals_the_cpu_partial_render():
    """gsplat renders every tile; ``_background_outside`` blanks the rest as the CPU path
    leaves them (checked here on the CPU render, the only one this machine has)."""
    from core.splat.render import _background_outside

    params = scene_tensors(n=200, degree=2)
    w, h = 48, 40
    K, V = camera(w, h)
    tiles = torch.tensor([[True, False, True], [False, True, False], [False, False, True]])
    bg = torch.tensor([0.3, 0.6, 0.9], dtype=torch.float64)
    full = rasterize(*params, K, V, w, h, background=bg)
    part = rasterize(*params, K, V, w, h, background=bg, tiles=tiles)
    blanked = _background_outside(full, tiles, 16, bg)
    for f in ("rgb", "alpha", "depth"):
        torch.testing.assert_close(getattr(blanked, f), getattr(part, f), rtol=1e-12, atol=1e-12)
    assert not torch.allclose(full.rgb, part.rgb)


def _needles(dtype, n=300, w=64, h=48, seed=5):
    """Screen-space Gaussians as thin as the 0.3 px² filter allows (σ 0.55–1.5 px across, 5–60 px
    along, any angle), opacities from just above 1/255: the ellipses cover little of their
    boxes, the case where the kernels' per-row spans skip the most."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, np.pi, n)
    s_long, s_thin = rng.uniform(5, 60, n), rng.uniform(0.55, 1.5, n)
    rot = np.stack([np.cos(angle), -np.sin(angle), np.sin(angle), np.cos(angle)], 1).reshape(n, 2, 2)
    cov = rot @ (np.stack([s_long ** 2, s_thin ** 2], 1)[:, :, None] * rot.transpose(0, 2, 1))
    inv = np.linalg.inv(cov)
    t = lambda a: torch.tensor(a, dtype=dtype)  # noqa: E731
    faint = np.where(rng.random(n) < 0.3, rng.uniform(0.004, 0.01, n), rng.uniform(0.01, 1, n))
    return dict(means2d=t(rng.uniform([-10, -10], [w + 10, h + 10], (n, 2))).requires_grad_(),
                conics=t(np.stack([inv[:, 0, 0], inv[:, 0, 1], inv[:, 1, 1]], 1)).requires_grad_(),
                colors=t(rng.uniform(0, 1, (n, 3))).requires_grad_(),
                opac=t(faint).requires_grad_(),
                depths=t(rng.uniform(1, 5, n)).requires_grad_(),
                radii=torch.tensor(np.ceil(3 * np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1]], 1))).astype(np.int32)))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_thin_rotated_gaussians_composite_as_the_per_pixel_reference(dtype):
    """The numba kernels visit only each row's span of the α ≥ 1/255 ellipse; the torch twin
    tests every pixel of every tile. A pixel left out would differ by ≥ α·T ≈ 1/255."""
    w, h = 64, 48
    g = _needles(dtype, w=w, h=h)
    bg = torch.tensor([0.2, 0.5, 0.9], dtype=dtype)
    bins = bin_gaussians(g["means2d"].detach(), g["radii"], g["depths"].detach(), w, h)
    weights = torch.rand(h, w, 3, generator=torch.Generator().manual_seed(2), dtype=dtype)
    out = {}
    for backend in ("numba", "torch"):
        for k in ("means2d", "conics", "colors", "opac", "depths"):
            g[k].grad = None
        rgb, alpha, depth = composite(g["means2d"], g["conics"], g["colors"], g["opac"], g["depths"], bg, bins, w, h,
                                      backend)
        ((rgb * weights).sum() + alpha.sum() + 0.1 * depth.sum()).backward()
        out[backend] = [rgb, alpha, depth] + [g[k].grad for k in ("means2d", "conics", "colors", "opac", "depths")]
    assert 0.3 < float(out["torch"][1].detach().mean()) < 0.99  # layered, not saturated
    tol = dict(atol=1e-10, rtol=1e-8) if dtype == torch.float64 else dict(atol=2e-4, rtol=1e-3)
    for a, b in zip(out["numba"], out["torch"]):
        np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), **tol)
