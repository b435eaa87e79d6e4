"""Procrustes and ICP recover known transforms exactly on synthetic points."""

import numpy as np
import pytest

from core.register.icp import icp
from core.register.rigid import (apply, batched_kabsch, make_transform, procrustes, rotation_error_deg,
                                 scale_of)
from core.gaussians import rotation_from_quat
from tests.helpers.fields import surface_samples


def random_similarity(rng, scale=1.0):
    q = rng.normal(size=4)
    return make_transform(rotation_from_quat(q), rng.normal(size=3), scale)


@pytest.mark.parametrize("scale", [False, True])
def test_procrustes_recovers_a_transform_exactly(scale):
    rng = np.random.default_rng(0)
    T = random_similarity(rng, 1.7 if scale else 1.0)
    src = rng.normal(size=(50, 3))
    est = procrustes(src, apply(T, src), weights=rng.uniform(0.1, 1, 50), scale=scale)
    np.testing.assert_allclose(est, T, atol=1e-10)


def test_procrustes_is_the_weighted_least_squares_solution():
    """Outliers with zero weight are ignored; the weighted fit beats nearby transforms."""
    rng = np.random.default_rng(1)
    T = random_similarity(rng)
    src = rng.normal(size=(40, 3))
    dst = apply(T, src) + 0.01 * rng.normal(size=(40, 3))
    dst[:5] += 10.0
    w = np.r_[np.zeros(5), np.ones(35)]
    est = procrustes(src, dst, weights=w)
    assert rotation_error_deg(est, T) < 1.0
    cost = lambda M: (w * ((apply(M, src) - dst) ** 2).sum(1)).sum()  # noqa: E731
    for _ in range(20):
        d = make_transform(rotation_from_quat(np.r_[1, 1e-3 * rng.normal(size=3)]), 1e-3 * rng.normal(size=3))
        assert cost(d @ est) >= cost(est) - 1e-12


def test_procrustes_never_returns_a_mirror():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(30, 3))
    est = procrustes(src, src * np.array([1, 1, -1]))  # the best orthogonal map is a mirror
    assert np.linalg.det(est[:3, :3]) > 0


def test_batched_kabsch_equals_procrustes():
    rng = np.random.default_rng(3)
    src, dst = rng.normal(size=(8, 3, 3)), rng.normal(size=(8, 3, 3))
    for scale in (False, True):
        batch = batched_kabsch(src, dst, scale)
        for b in range(8):
            np.testing.assert_allclose(batch[b], procrustes(src[b], dst[b], scale=scale), atol=1e-9)


@pytest.mark.parametrize("scale", [False, True])
def test_icp_recovers_a_transform_from_a_rough_start(scale):
    rng = np.random.default_rng(4)
    pts, normals, _ = surface_samples(4000, rng)
    T = random_similarity(rng, 1.3 if scale else 1.0)
    tgt, tgt_n = apply(T, pts), normals @ T[:3, :3].T / scale_of(T)
    start = make_transform(rotation_from_quat(np.r_[1, 0.03, -0.02, 0.02]), [0.02, -0.03, 0.01]) @ T
    if scale:
        start[:3, :3] *= 1.03
    res = icp(pts, tgt, start, [0.2, 0.1, 0.05], tgt_normals=tgt_n, scale=scale, iterations=50, tol=1e-12)
    np.testing.assert_allclose(res.target_from_source, T, atol=1e-6)
    assert res.fitness == 1.0 and res.rmse < 1e-6


def test_match_features_are_both_ways_nearest_neighbours():
    from core.register.ransac import match_features

    rng = np.random.default_rng(0)
    fs, ft = rng.normal(size=(40, 5)), rng.normal(size=(30, 5))
    d = ((fs[:, None] - ft[None]) ** 2).sum(2)  # brute force
    expected = {(i, int(d[i].argmin())) for i in range(40)} | {(int(d[:, j].argmin()), j) for j in range(30)}
    got = match_features(fs, ft)
    assert {tuple(map(int, c)) for c in got} == expected and len(got) == len(expected)


def test_translation_error_at_a_point_is_that_point_s_displacement():
    """A rotation error about the object's centre ``c`` moves ``c`` not at all, but moves
    a frame origin ``|c|`` away by 2|c| sin(θ/2): the figure at the origin mixes rotation in."""
    from core.gaussians import rotation_from_quat
    from core.register.rigid import translation_error

    truth = make_transform(rotation_from_quat([0.9, 0.1, -0.3, 0.2]), [4.0, -1.0, 2.0])
    c = np.array([3.0, 0.0, 0.0])  # the object's centre, source frame
    theta = np.radians(0.5)
    spin = make_transform(rotation_from_quat([np.cos(theta / 2), 0, 0, np.sin(theta / 2)]), [0, 0, 0])
    about_c = make_transform(np.eye(3), c) @ spin @ make_transform(np.eye(3), -c)  # a turn about c
    est = truth @ about_c
    assert translation_error(est, truth, c[None]) < 1e-9
    assert np.isclose(translation_error(est, truth), 2 * 3.0 * np.sin(theta / 2))
    shifted = make_transform(np.eye(3), [0.0, 0.02, 0.0]) @ truth  # a pure shift in the target frame
    assert np.isclose(translation_error(shifted, truth, c[None]), 0.02)
    assert np.isclose(translation_error(shifted, truth), 0.02)
