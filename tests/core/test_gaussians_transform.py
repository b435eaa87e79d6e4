"""Gaussians under a similarity transform: positions, shapes and view-dependent (SH) colour."""

import numpy as np
import pytest
import torch

from core.gaussians import Gaussians, quat_from_rotation, rotation_from_quat, sh_basis, sh_rotation
from core.splat.sh import sh_basis as sh_basis_torch
from core.splat.sh import sh_to_color


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return rotation_from_quat(q)


def similarity(rng, scale: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = scale * random_rotation(rng)
    T[:3, 3] = rng.normal(size=3)
    return T


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def colors(g: Gaussians, dirs: np.ndarray) -> np.ndarray:
    """[N, 3] raw SH colour of each Gaussian along its direction ``dirs [N, 3]`` (the renderer's function)."""
    return sh_to_color(g.sh_degree, torch.from_numpy(dirs), torch.from_numpy(g.sh.astype(np.float64))).numpy()


def covariances(g: Gaussians) -> np.ndarray:
    R = rotation_from_quat(g.quats)
    return R @ (np.exp(2 * g.log_scales.astype(np.float64))[:, :, None] * np.swapaxes(R, 1, 2))


def test_numpy_sh_basis_matches_the_renderers():
    dirs = unit(np.random.default_rng(0).normal(size=(100, 3)))
    np.testing.assert_allclose(sh_basis(3, dirs), sh_basis_torch(3, torch.from_numpy(dirs)).numpy(), atol=1e-12)
    assert sh_basis(1, dirs).shape == (100, 4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_colour_follows_the_rotation(seed):
    rng = np.random.default_rng(seed)
    g = Gaussians.random(200, sh_degree=3, seed=seed)
    T = similarity(rng, scale=rng.uniform(0.3, 3.0))
    R = T[:3, :3] / np.cbrt(np.linalg.det(T[:3, :3]))
    out = g.transformed(T)
    d = unit(rng.normal(size=(len(g), 3)))  # a view direction in the new frame per Gaussian
    np.testing.assert_allclose(colors(out, d), colors(g, d @ R), atol=1e-5)  # d @ R = R⁻¹ d
    np.testing.assert_array_equal(out.sh[:, 0], g.sh[:, 0])  # DC is view-independent


def test_band_matrices_are_orthogonal_and_compose():
    rng = np.random.default_rng(3)
    R1, R2 = random_rotation(rng), random_rotation(rng)
    M1, M2 = sh_rotation(3, R1), sh_rotation(3, R2)
    np.testing.assert_allclose(M1 @ M1.T, np.eye(16), atol=1e-10)
    np.testing.assert_allclose(sh_rotation(3, R2 @ R1), M2 @ M1, atol=1e-10)


def test_means_and_covariances():
    rng = np.random.default_rng(4)
    g = Gaussians.random(100, sh_degree=2, seed=4)
    s = 1.7
    T = similarity(rng, s)
    R = T[:3, :3] / s
    out = g.transformed(T)
    np.testing.assert_allclose(out.means, g.means @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    np.testing.assert_allclose(covariances(out), s**2 * R @ covariances(g) @ R.T, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(out.log_scales, g.log_scales + np.log(s), atol=1e-6)
    np.testing.assert_array_equal(out.opacity_logits, g.opacity_logits)
    assert out.means.dtype == g.means.dtype == np.float32 and out.sh.dtype == np.float32


def test_identity_is_a_no_op():
    g = Gaussians.random(50, sh_degree=3, seed=5)
    out = g.transformed(np.eye(4))
    for name in ("means", "quats", "log_scales", "opacity_logits"):
        np.testing.assert_array_equal(getattr(out, name), getattr(g, name), err_msg=name)
    np.testing.assert_allclose(out.sh, g.sh, atol=1e-6)


def test_two_transforms_equal_their_product():
    rng = np.random.default_rng(6)
    g = Gaussians.random(50, sh_degree=3, seed=6)
    T1, T2 = similarity(rng, 0.6), similarity(rng, 2.5)
    a, b = g.transformed(T1).transformed(T2), g.transformed(T2 @ T1)
    np.testing.assert_allclose(a.means, b.means, atol=1e-5)
    sign = np.sign(np.sum(a.quats * b.quats, axis=1, keepdims=True))  # q and −q are one rotation
    np.testing.assert_allclose(a.quats, sign * b.quats, atol=1e-5)
    np.testing.assert_allclose(a.log_scales, b.log_scales, atol=1e-5)
    np.testing.assert_allclose(a.sh, b.sh, atol=1e-5)


def test_sh_degree_0_is_unchanged():
    g = Gaussians.random(10, sh_degree=0, seed=7)
    out = g.transformed(similarity(np.random.default_rng(7), 2.0))
    np.testing.assert_array_equal(out.sh, g.sh)


@pytest.mark.parametrize("A", [np.diag([1.0, 2.0, 1.0]), np.diag([1.0, 1.0, -1.0]),
                               np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])])
def test_not_a_similarity_raises_unless_approximated(A):
    g = Gaussians.random(10, sh_degree=1, seed=8)
    T = np.eye(4)
    T[:3, :3] = A
    with pytest.raises(ValueError, match="not a rotation × uniform scale"):
        g.transformed(T)
    out = g.transformed(T, approximate=True)
    np.testing.assert_allclose(out.means, g.means @ A.T, atol=1e-6)
    with pytest.raises(ValueError, match="expected \\(4, 4\\)"):
        g.transformed(np.eye(3))


def test_quat_from_rotation_round_trips():
    rng = np.random.default_rng(9)
    for R in [random_rotation(rng) for _ in range(20)] + [np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1])]:
        np.testing.assert_allclose(rotation_from_quat(quat_from_rotation(R)), R, atol=1e-12)
