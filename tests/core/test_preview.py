"""The viewport preview's numpy side: texture packing equals the PLY's attributes, depth
order equals numpy's argsort of view-space depth, projection ↔ intrinsics round trip."""

import numpy as np
from scipy.spatial.transform import Rotation

from core.gaussians import SH_C0, Gaussians, sh_basis
from core.io.ply import read_ply, write_ply
from core.preview import (CV_FROM_GL, TEXTURE_WIDTH, depth_order, intrinsics_from_projection, pack_static,
                          projection_from_intrinsics, quad_indices, subsample, view_colors)


def test_packing_equals_the_ply_attributes(tmp_path):
    write_ply(tmp_path / "g.ply", Gaussians.random(5000, sh_degree=1, seed=2))
    g = read_ply(tmp_path / "g.ply")
    tex = pack_static(g, size_scale=1.5)
    assert tex.shape[1:] == (TEXTURE_WIDTH, 4) and tex.shape[0] * TEXTURE_WIDTH >= 3 * len(g)
    t = tex.reshape(-1, 4)[: 3 * len(g)].reshape(len(g), 3, 4)
    np.testing.assert_array_equal(t[:, 0, :3], g.means)
    np.testing.assert_allclose(t[:, 0, 3], 1 / (1 + np.exp(-g.opacity_logits.astype(np.float64))), rtol=1e-6)
    R = Rotation.from_quat(g.quats[:, [1, 2, 3, 0]]).as_matrix()  # scipy: xyzw
    S2 = (1.5 * np.exp(g.log_scales.astype(np.float64))) ** 2
    cov = np.einsum("nij,nj,nkj->nik", R, S2, R)
    tol = 1e-5 * np.abs(cov).max(axis=(1, 2))[:, None]  # float32 arithmetic
    assert (np.abs(t[:, 1, :3] - cov[:, 0, :]) <= tol).all()
    assert (np.abs(t[:, 2, :3] - np.stack([cov[:, 1, 1], cov[:, 1, 2], cov[:, 2, 2]], 1)) <= tol).all()
    assert not t[:, 1:, 3].any()


def test_depth_order_is_argsort_of_view_depth():
    rng = np.random.default_rng(0)
    means = rng.normal(size=(20000, 3)).astype(np.float32)
    V = np.eye(4)
    V[:3, :3] = Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix()
    V[:3, 3] = [0.1, 0.2, -6.0]
    order = depth_order(means, V)
    z_view = (means.astype(np.float64) @ V[:3, :3].T + V[:3, 3])[:, 2]
    assert len(np.unique(z_view)) == len(z_view)  # no ties: one right order
    np.testing.assert_array_equal(order, np.argsort(z_view, kind="stable"))  # farthest (most negative z) first
    depth = -z_view[order]
    assert (np.diff(depth) <= 0).all()  # back to front


def test_quads_follow_the_order():
    order = np.array([2, 0, 1], np.int32)
    tris = quad_indices(order)
    assert tris.shape == (6, 3)
    np.testing.assert_array_equal(tris[:2], [[8, 9, 10], [8, 10, 11]])
    assert set(tris[2:4].ravel()) == {0, 1, 2, 3}


def test_projection_round_trip_and_orthographic():
    K = np.array([[400.0, 0, 310.0], [0, 390.0, 250.0], [0, 0, 1]])
    P = projection_from_intrinsics(K, 640, 480)
    intr, persp = intrinsics_from_projection(P, 640, 480)
    assert persp
    np.testing.assert_allclose(intr, [400, 390, 310, 250])
    # a point through P lands on the pixel the pinhole model gives (top-left origin, y down)
    X_cv = np.array([0.3, -0.2, 2.5])
    clip = P @ np.r_[CV_FROM_GL[:3, :3] @ X_cv, 1]
    ndc = clip[:2] / clip[3]
    u, v = (ndc[0] + 1) * 320, (1 - ndc[1]) * 240
    np.testing.assert_allclose([u, v], [400 * 0.3 / 2.5 + 310, 390 * -0.2 / 2.5 + 250])
    O = np.diag([2 / 10.0, 2 / 8.0, -0.01, 1.0])  # orthographic, 10 × 8 units
    intr, persp = intrinsics_from_projection(O, 640, 480)
    assert not persp
    np.testing.assert_allclose(intr, [64, 60, 320, 240])


def test_view_colors_follow_sh():
    g = Gaussians.random(300, sh_degree=2, seed=4)
    eye = np.array([3.0, -1.0, 2.0])
    c = view_colors(g, eye, 2).reshape(-1, 4)[:300]
    d = g.means - eye
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    want = np.maximum(0.5 + np.einsum("nk,nkc->nc", sh_basis(2, d), g.sh.astype(np.float64)), 0)
    np.testing.assert_allclose(c[:, :3], want, rtol=1e-5, atol=1e-6)
    flat = view_colors(g, eye, 0).reshape(-1, 4)[:300]
    np.testing.assert_allclose(flat[:, :3], np.maximum(0.5 + SH_C0 * g.sh[:, 0], 0), rtol=1e-6)
    np.testing.assert_array_equal(view_colors(g, eye, 3), view_colors(g, eye, 2))  # capped at the field's


def test_subsample_is_deterministic_and_sized():
    a, b = subsample(1000, 0.25), subsample(1000, 0.25)
    np.testing.assert_array_equal(a, b)
    assert len(a) == 250 and len(np.unique(a)) == 250 and (np.diff(a) > 0).all()
    np.testing.assert_array_equal(subsample(10, 1.0), np.arange(10))
