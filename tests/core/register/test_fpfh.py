"""Normals and FPFH: invariance to rigid motion, known normals, down-sampling."""

import numpy as np

from core.register.fpfh import BINS, estimate_normals, fpfh, voxel_downsample
from core.register.rigid import apply
from core.gaussians import rotation_from_quat
from tests.helpers.fields import surface_samples


def test_normals_of_a_plane_and_a_sphere():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-1, 1, (500, 2)), np.zeros(500)]
    n = estimate_normals(plane, 0.3, toward=np.array([0, 0, 5.0]))
    np.testing.assert_allclose(n, np.tile([0, 0, 1.0], (500, 1)), atol=1e-9)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = estimate_normals(d, 0.2)  # oriented away from the centroid: outward
    assert np.median((n * d).sum(1)) > 0.995


def test_fpfh_is_invariant_to_rigid_motion():
    rng = np.random.default_rng(1)
    pts, _, _ = surface_samples(3000, rng)
    pts = voxel_downsample(pts, 0.03)[0]
    n = estimate_normals(pts, 0.06)
    f = fpfh(pts, n, 0.15)
    R = rotation_from_quat(rng.normal(size=4))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [1, -2, 3]
    n2 = estimate_normals(apply(T, pts), 0.06)  # oriented outward in either frame
    # the same normals but where the orientation rule ties or the smallest eigenvalue is
    # double (corners, the rod's tip): a rounding-level difference picks another axis there
    assert np.mean(np.abs(n2 - n @ R.T).max(1) < 1e-6) > 0.98
    f2 = fpfh(apply(T, pts), n @ R.T, 0.15)
    np.testing.assert_allclose(f2, f, atol=1e-6)
    assert f.shape == (len(pts), 3 * BINS)
    np.testing.assert_allclose(f.reshape(-1, 3, BINS).sum(2), 100.0, rtol=1e-9)


def test_fpfh_tells_a_plane_from_an_edge():
    rng = np.random.default_rng(2)
    a = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)]
    b = np.c_[rng.uniform(-1, 1, 1000), np.zeros(1000), rng.uniform(0, 1, 1000)]
    pts = np.r_[a, b]
    f = fpfh(pts, estimate_normals(pts, 0.1), 0.25)
    far = np.abs(pts[:, 1]) > 0.5  # flat, far from the fold
    near = (np.abs(pts[:, 1]) < 0.05) & (pts[:, 2] < 0.05)
    spread = lambda rows: np.linalg.norm(rows - f[far].mean(0), axis=1).mean()  # noqa: E731
    assert spread(f[near]) > 5 * spread(f[far])


def test_voxel_downsample_averages_per_voxel():
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [1.2, 0.1, 0.1]])
    c, a = voxel_downsample(pts, 1.0, np.array([1.0, 3.0, 5.0]))
    order = np.argsort(c[:, 0])
    np.testing.assert_allclose(c[order], [[0.2, 0.2, 0.2], [1.2, 0.1, 0.1]])
    np.testing.assert_allclose(a[order], [2.0, 5.0])
