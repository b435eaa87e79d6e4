"""Direct alignment of a camera to a frozen scene: the analytic image Jacobian against
finite differences of the render, Levenberg–Marquardt against scipy, and both aligners
against the true pose of a perturbed camera."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from core.io.scene import read_scene
from core.splat.data import load_views
from core.splat.poses import (FEATURE_OCTAVES, HUBER, CameraPoses, PoseConfig, align_camera, blur, direct_step,
                              gauss_newton, image_jacobian, perturb, se3_exp, smooth_features)
from core.splat.render import rasterize
from tests.helpers.splat_scene import ground_truth, make_scene

EXTENT = 2.4


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """(render(K, cam_from_world) -> RenderOutput, a 64 px view of the true scene)."""
    g = ground_truth()
    t = [torch.tensor(getattr(g, k)) for k in ("means", "quats", "log_scales", "opacity_logits", "sh")]
    s = read_scene(make_scene(tmp_path_factory.mktemp("align"), n_views=5, size=64))
    view = load_views(s, 1.0, np.ones(3, np.float32), s.frames[:1])[0]
    w, h = view.camera.width, view.camera.height
    return (lambda K, V: rasterize(*t, K, V.float(), w, h, background=torch.ones(3))), view


def rotation_error_deg(A, B) -> float:
    rel = np.asarray(A, np.float64)[:3, :3] @ np.asarray(B, np.float64)[:3, :3].T
    return float(np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1))))


def test_image_jacobian_matches_finite_differences_of_the_render(scene):
    """Each of the six columns points where a small camera motion changes the render
    (cosine ≥ 0.8 with central differences; the image gradient is a local approximation)."""
    render, v = scene
    V = v.cam_from_world.double()
    out = render(v.K, V)
    J = image_jacobian(out.rgb, out.depth, out.alpha, v.K, EXTENT)
    scale = torch.tensor([1, 1, 1, EXTENT, EXTENT, EXTENT], dtype=torch.float64)
    h = 1e-3
    for k in range(6):
        e = torch.zeros(6, dtype=torch.float64)
        e[k] = h
        fd = (render(v.K, se3_exp(e * scale) @ V).rgb - render(v.K, se3_exp(-e * scale) @ V).rgb) / (2 * h)
        a, b = J[..., k].reshape(-1), fd.reshape(-1).float()
        assert float(a @ b / (a.norm() * b.norm())) > 0.8, k
        assert 0.5 < float(a.norm() / b.norm()) < 1.5, k


def test_smooth_features_match_scipy_filters():
    """Each level: the colour and the grey image's gradient magnitudes (× 2 s) blurred as
    scipy's Gaussian filter blurs them (edges replicated, 3 σ radius); the image itself below 1 px."""
    from scipy.ndimage import gaussian_filter

    image = torch.rand(24, 30, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    sigma = 1.5
    F = smooth_features(image, sigma).numpy()
    assert F.shape == (24, 30, 5 * len(FEATURE_OCTAVES))
    gy, gx = np.gradient(image.numpy().mean(-1))
    for k, octave in enumerate(FEATURE_OCTAVES):
        s = sigma * octave
        f = lambda a: gaussian_filter(a, s, mode="nearest", truncate=np.ceil(3 * s) / s)  # noqa: E731
        ref = np.concatenate([np.stack([f(image.numpy()[..., c]) for c in range(3)], -1),
                              2 * s * np.stack([f(np.abs(gx)), f(np.abs(gy))], -1)], -1)
        np.testing.assert_allclose(F[..., 5 * k:5 * k + 5], ref, atol=1e-10)
    assert torch.equal(smooth_features(image, 0.5), blur(image, 0.5))  # below 1 px the colour path


def test_feature_jacobian_matches_finite_differences_of_the_features(scene):
    """The direct step's Jacobian on smooth features (their gradient times each pixel's
    motion) points where a small camera motion moves the features of the render."""
    render, v = scene
    V = v.cam_from_world.double()
    out = render(v.K, V)
    J = image_jacobian(smooth_features(out.rgb, 2.0), out.depth, out.alpha, v.K, EXTENT)
    scale = torch.tensor([1, 1, 1, EXTENT, EXTENT, EXTENT], dtype=torch.float64)
    h = 1e-3
    for k in range(6):
        e = torch.zeros(6, dtype=torch.float64)
        e[k] = h
        moved = [smooth_features(render(v.K, se3_exp(sign * e * scale) @ V).rgb, 2.0) for sign in (1, -1)]
        a, b = J[..., k].reshape(-1), ((moved[0] - moved[1]) / (2 * h)).reshape(-1).float()
        assert float(a @ b / (a.norm() * b.norm())) > 0.8, k
        assert 0.5 < float(a.norm() / b.norm()) < 1.5, k
    eps = direct_step(out.rgb, out.depth, out.alpha, v.image, v.K, EXTENT, sigma=2.0, min_alpha=0.1, features=True)
    assert eps.shape == (6,) and bool(torch.isfinite(eps).all())  # the alpha mask spans all 15 channels


def test_levenberg_marquardt_matches_scipy_on_a_curve_fit():
    from scipy.optimize import least_squares

    t = torch.linspace(0, 3, 40, dtype=torch.float64)
    y = 2.0 * torch.exp(-1.3 * t) + 0.05 * torch.sin(7 * t)  # not exactly the model: a real residual
    residual = lambda x: x[0] * torch.exp(-x[1] * t) - y  # noqa: E731
    ours = gauss_newton(residual, torch.tensor([1.0, 0.5]), iters=30)
    ref = least_squares(lambda x: residual(torch.tensor(x)).numpy(), [1.0, 0.5], method="lm").x
    np.testing.assert_allclose(ours.numpy(), ref, atol=1e-6)


@pytest.mark.parametrize("features", [False, True])
def test_direct_steps_recover_a_perturbed_camera(scene, features):
    """Steps from one render each (as in training) bring a camera 3° / 3 % off to the truth;
    on smooth features while blurred (the colour after), within the same bound."""
    render, v = scene
    true = v.camera.cam_from_world
    off = torch.from_numpy(perturb(true[None], 3.0, 0.03 * EXTENT, seed=2)[0])
    scale = torch.tensor([1, 1, 1, EXTENT, EXTENT, EXTENT], dtype=torch.float64)
    x = torch.zeros(6, dtype=torch.float64)
    for k in range(12):
        V = se3_exp(x * scale) @ off
        out = render(v.K, V)
        x = x + direct_step(out.rgb, out.depth, out.alpha, v.image, v.K, EXTENT, sigma=2.0 if k < 6 else 0.0,
                            features=features)
    assert rotation_error_deg(off, true) > 2.9
    assert rotation_error_deg(se3_exp(x * scale) @ off, true) < 0.3


def test_align_camera_is_precise_on_a_frozen_scene(scene):
    render, v = scene
    true = v.camera.cam_from_world
    off = torch.from_numpy(perturb(true[None], 3.0, 0.03 * EXTENT, seed=3)[0])
    x = align_camera(lambda K, V: render(K, V).rgb, v.K, off, v.image, torch.zeros(6, dtype=torch.float64),
                     EXTENT, iters=4)
    fitted = se3_exp(x * torch.tensor([1, 1, 1, EXTENT, EXTENT, EXTENT], dtype=torch.float64)) @ off
    assert rotation_error_deg(fitted, true) < 0.05
    centre = lambda V: np.linalg.inv(np.asarray(V, np.float64))[:3, 3]  # noqa: E731
    assert np.linalg.norm(centre(fitted) - centre(true)) < 0.002 * EXTENT


def test_direct_step_prior_solves_the_augmented_least_squares(scene):
    """With a prior the step minimises Σ w (r + J ε)² + damping Σ diag(A) ε² + Σ λ (x + ε)²:
    numpy's least squares on the stacked rows gives the same ε; where the photos say
    nothing (a flat image) it takes the camera back to its initial pose (ε = −x)."""
    render, v = scene
    V = v.cam_from_world.double()
    out = render(v.K, V)
    twist = torch.tensor([0.01, -0.02, 0.005, 0.01, 0.0, -0.01], dtype=torch.float64)
    target = render(v.K, se3_exp(twist * torch.tensor([1, 1, 1, EXTENT, EXTENT, EXTENT])) @ V).rgb
    x = torch.tensor([0.02, 0.01, -0.03, 0.01, 0.02, 0.0], dtype=torch.float64)
    lam = torch.tensor([3e3, 3e3, 3e3, 4e2, 4e2, 0.0], dtype=torch.float64)
    eps = direct_step(out.rgb, out.depth, out.alpha, target, v.K, EXTENT, prior=lam, x=x)
    J = image_jacobian(out.rgb, out.depth, out.alpha, v.K, EXTENT).reshape(-1, 6).double().numpy()
    r = (out.rgb - target).reshape(-1).double().numpy()
    w = np.minimum(HUBER / np.maximum(np.abs(r), 1e-12), 1.0)
    d = np.sqrt(1e-2 * ((w[:, None] * J * J).sum(0) + 1e-12))
    rows = np.concatenate([np.sqrt(w)[:, None] * J, np.diag(d), np.diag(np.sqrt(lam.numpy()))])
    rhs = np.concatenate([-np.sqrt(w) * r, np.zeros(6), -np.sqrt(lam.numpy()) * x.numpy()])
    ref = np.linalg.lstsq(rows, rhs, rcond=None)[0]
    np.testing.assert_allclose(eps.numpy(), ref, rtol=1e-6, atol=1e-9)
    free = eps - direct_step(out.rgb, out.depth, out.alpha, target, v.K, EXTENT)
    assert float(free.abs().max()) > 1e-4  # the prior changed the step
    flat = torch.full_like(out.rgb, 0.5)
    back = direct_step(flat, out.depth, out.alpha, flat, v.K, EXTENT, prior=lam, x=x)
    np.testing.assert_allclose(back[:5].numpy(), -x[:5].numpy(), rtol=1e-6)
    assert abs(float(back[5])) < 1e-9  # no prior on that component, no data: no move


def test_prior_weights_follow_the_expected_errors():
    """λ = (Huber threshold / σ)² on (ω, ν / extent); no prior without σ."""
    assert CameraPoses(2, PoseConfig(), EXTENT, 10).prior_weights() is None
    lam = CameraPoses(2, PoseConfig(prior_deg=0.5, prior_pct=2.0), EXTENT, 10).prior_weights()
    np.testing.assert_allclose(lam.numpy(), [(HUBER / np.radians(0.5)) ** 2] * 3 + [(HUBER / 0.02) ** 2] * 3)


def test_direct_update_with_a_prior_returns_a_camera_the_photo_does_not_hold():
    """``CameraPoses.direct_update`` hands the camera's own correction to the step in the
    step's units (rotation in radians, translation / extent): on a flat render, which says
    nothing about the pose, a prior on both takes both back to 0 in one step."""
    from types import SimpleNamespace

    cfg = PoseConfig(start=0, relax=1.0, max_step=10.0, direct_blur=0.0, prior_deg=0.5, prior_pct=1.0)
    poses = CameraPoses(2, cfg, EXTENT, 10)
    with torch.no_grad():
        poses.rot[1] += torch.tensor([0.01, -0.02, 0.005])
        poses.trans[1] += torch.tensor([0.01, 0.0, -0.02])
    flat = torch.full((12, 16, 3), 0.5)
    out = SimpleNamespace(rgb=flat, depth=torch.ones(12, 16), alpha=torch.ones(12, 16))
    K = torch.tensor([[20.0, 0, 8], [0, 20.0, 6], [0, 0, 1]])
    poses.direct_update(1, out, flat, K, step=3)
    assert float(poses.rot[1].abs().max()) < 1e-6 and float(poses.trans[1].abs().max()) < 1e-6
    assert float(poses.rot[0].abs().max()) == 0.0  # the other camera is not touched
