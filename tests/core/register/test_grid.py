"""The sampled density grid against the analytic density of each Gaussian."""

import numpy as np

from core.gaussians import Gaussians, quat_from_rotation, rotation_from_quat
from core.register.grid import MAX_REACH, sample_grid


def one_gaussian(mean, scales, quat, opacity, color):
    sh = ((np.asarray(color) - 0.5) / 0.28209479177387814).reshape(1, 1, 3)
    logit = np.log(opacity / (1 - opacity))
    return Gaussians(np.array([mean], np.float64), np.array([quat], np.float64),
                     np.log(np.array([scales], np.float64)), np.array([logit]), sh)


def test_grid_of_one_gaussian_is_its_analytic_density():
    q = np.array([0.9, 0.2, -0.3, 0.25])
    g = one_gaussian([0.1, -0.05, 0.2], [0.12, 0.05, 0.08], q, 0.7, [0.2, 0.6, 0.9])
    grid = sample_grid(g, np.array([-0.5, -0.5, -0.4]), np.array([0.6, 0.5, 0.7]), 24)  # 3σ within MAX_REACH voxels
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in grid.density.shape], indexing="ij"), -1).reshape(-1, 3)
    x = grid.centres(idx) - g.means[0]
    # independent: Σ = (R S)(R S)ᵀ from the normalised quaternion, density via a linear solve
    R = rotation_from_quat(q / np.linalg.norm(q))
    M = R * np.array([0.12, 0.05, 0.08])
    Sigma = M @ M.T
    expected = 0.7 * np.exp(-0.5 * np.einsum("ni,ni->n", x, np.linalg.solve(Sigma, x.T).T))
    # inside the 3σ box (per axis σ_k = sqrt(Σ_kk)) the grid is exact, outside it is zero
    inside = np.all(np.abs(x) <= 3 * np.sqrt(np.diag(Sigma)) + 1e-9, axis=1)
    got = grid.density.reshape(-1)
    np.testing.assert_allclose(got[inside], expected[inside], rtol=1e-10, atol=1e-14)
    assert np.all(got[~inside] == 0)
    assert expected[~inside].max() < 0.7 * np.exp(-0.5 * 9) + 1e-12
    np.testing.assert_allclose(grid.color.reshape(-1, 3)[got > 0], np.tile([0.2, 0.6, 0.9], ((got > 0).sum(), 1)),
                               atol=1e-6)
    assert abs(grid.voxel - 1.1 / 24) < 1e-12


def test_colour_is_the_density_weighted_mean_and_sums_add():
    a = one_gaussian([0, 0, 0], [0.1, 0.1, 0.1], quat_from_rotation(np.eye(3)), 0.5, [1, 0, 0])
    b = one_gaussian([0.05, 0, 0], [0.1, 0.1, 0.1], quat_from_rotation(np.eye(3)), 0.9, [0, 0, 1])
    ab = Gaussians(*[np.concatenate([getattr(a, k), getattr(b, k)]) for k in
                     ("means", "quats", "log_scales", "opacity_logits", "sh")])
    box = (np.full(3, -0.4), np.full(3, 0.4))
    ga, gb, gab = (sample_grid(g, *box, 32) for g in (a, b, ab))
    np.testing.assert_allclose(gab.density, ga.density + gb.density, atol=1e-12)
    w = gab.density > 1e-6
    red = ga.density[w] / gab.density[w]
    np.testing.assert_allclose(gab.color[w][:, 0], red, atol=1e-6)
    np.testing.assert_allclose(gab.color[w][:, 2], 1 - red, atol=1e-6)


def test_big_gaussians_are_cut_at_max_reach():
    g = one_gaussian([0, 0, 0], [1.0, 1.0, 1.0], quat_from_rotation(np.eye(3)), 0.5, [0.5, 0.5, 0.5])
    grid = sample_grid(g, np.full(3, -1.0), np.full(3, 1.0), 64)
    touched = np.argwhere(grid.density[:, 32, 32] > 0).ravel()
    assert touched.max() - touched.min() + 1 <= 2 * MAX_REACH + 1
