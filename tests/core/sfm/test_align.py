"""The adaptive Sim3 RANSAC aligner: scale-free, robust to outlier cameras."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.sfm.align import (LOOSE_ROLL_DEG, AlignConfig, Sim3, align_sim3, roll_uncertainty_deg, rotation_angles,
                            similarity_from_rotations, umeyama)


def _scene(scale: float, n: int = 60, outlier_ratio: float = 0.3, seed: int = 0):
    """Target centres [n, 3] spread over ``scale``, source = known Sim3 inverse plus noise."""
    rng = np.random.default_rng(seed)
    target = rng.uniform(-scale, scale, (n, 3)) * [1.0, 1.0, 0.2]
    rotation = Rotation.from_rotvec([0.3, -0.5, 1.0]).as_matrix()
    target_from_source = Sim3(2.5, rotation, np.array([3.0, -1.0, 2.0]) * scale)
    source = target_from_source.inverse().apply(target + rng.normal(0, 0.005 * scale, target.shape))
    bad = rng.permutation(n)[: int(outlier_ratio * n)]
    target = target.copy()
    target[bad] += rng.uniform(-scale, scale, (len(bad), 3))
    outlier = np.zeros(n, bool)
    outlier[bad] = True
    return source, target, target_from_source, outlier


def _error(result, truth: Sim3, scale: float) -> tuple[float, float, float]:
    """(relative scale error, rotation error deg, translation error / scale)."""
    est = result.target_from_source
    angle = np.rad2deg(rotation_angles(est.rotation[None], truth.rotation[None])[0])
    dt = np.linalg.norm(est.translation - truth.translation) / scale
    return abs(est.scale / truth.scale - 1), angle, dt


def test_umeyama_exact():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(10, 3))
    truth = Sim3(0.3, Rotation.random(random_state=2).as_matrix(), np.array([1.0, 2.0, 3.0]))
    est = umeyama(src, truth.apply(src))
    np.testing.assert_allclose(est.matrix(), truth.matrix(), atol=1e-9)
    np.testing.assert_allclose(est.inverse().apply(truth.apply(src)), src, atol=1e-9)


@pytest.mark.parametrize("scale", [0.01, 1.0, 100.0])
def test_adaptive_recovers_sim3_at_any_scale(scale):
    source, target, truth, outlier = _scene(scale)
    result = align_sim3(source, target, AlignConfig(threshold=0.05))
    assert result is not None
    ds, angle, dt = _error(result, truth, scale)
    assert ds < 0.01 and angle < 0.5 and dt < 0.02, (ds, angle, dt)
    assert not result.inliers[outlier].any()
    assert result.inliers[~outlier].mean() > 0.9
    assert result.threshold < 0.1 * scale  # the threshold followed the data's scale


def test_fixed_threshold_fails_at_some_scale():
    """The same initial threshold without adaptation: right at scale 1, wrong at 0.01."""
    fixed = AlignConfig(threshold=0.05, adaptive=False)
    source, target, truth, outlier = _scene(1.0)
    ds, angle, dt = _error(align_sim3(source, target, fixed), truth, 1.0)
    assert ds < 0.01 and angle < 0.5 and dt < 0.02
    source, target, truth, outlier = _scene(0.01)
    result = align_sim3(source, target, fixed)
    ds, angle, dt = _error(result, truth, 0.01)
    assert result.inliers[outlier].any()  # every camera is "inlier": outliers bias the fit
    assert ds > 0.01 or angle > 0.5 or dt > 0.02, (ds, angle, dt)


def test_rotations_reject_cameras_whose_orientation_disagrees():
    source, target, truth, outlier = _scene(1.0, outlier_ratio=0.0)
    rng = np.random.default_rng(3)
    rot_s = Rotation.random(len(source), random_state=4).as_matrix()
    rot_t = truth.rotation @ rot_s
    flipped = rng.permutation(len(source))[:15]
    rot_t[flipped] = Rotation.random(15, random_state=5).as_matrix() @ rot_t[flipped]
    result = align_sim3(source, target, AlignConfig(threshold=0.05), rot_s, rot_t)
    assert not result.inliers[flipped].any()
    assert result.inliers.sum() >= len(source) - 15 - 3


def _street(n: int = 40, seed: int = 0):
    """Cameras along a 50 m straight street (0.1 m of lateral and vertical scatter), their
    centres known to 0.3 m in the target frame (as GPS is to metres along a real street), a
    known Sim3, rotations."""
    rng = np.random.default_rng(seed)
    target = np.c_[np.linspace(0, 50, n), rng.normal(0, 0.1, n), rng.normal(0, 0.1, n)]
    truth = Sim3(1.7, Rotation.from_rotvec([0.4, 0.2, -0.9]).as_matrix(), np.array([1.0, 2.0, 3.0]))
    source = truth.inverse().apply(target + rng.normal(0, 0.3, target.shape))
    rot_s = Rotation.random(n, random_state=seed + 1).as_matrix()
    rot_t = Rotation.from_rotvec(rng.normal(0, 0.002, (n, 3))).as_matrix() @ truth.rotation @ rot_s
    return source, target, truth, rot_s, rot_t


def test_cameras_along_a_street_need_their_rotations_to_fix_the_roll():
    """Centres on a line leave the rotation about it free: the centres-only fit's roll
    uncertainty says so, and the fit with the cameras' rotations recovers the truth."""
    source, target, truth, rot_s, rot_t = _street()
    centres_only = align_sim3(source, target, AlignConfig(threshold=1.0))
    assert _error(centres_only, truth, 50.0)[1] > 5  # the roll follows the noise
    assert roll_uncertainty_deg(target, centres_only) > LOOSE_ROLL_DEG
    with_rotations = align_sim3(source, target, AlignConfig(threshold=1.0), rot_s, rot_t)
    assert _error(with_rotations, truth, 50.0)[1] < 0.5 and abs(with_rotations.target_from_source.scale - 1.7) < 0.02
    direct = similarity_from_rotations(source, target, rot_s, rot_t)
    assert np.rad2deg(rotation_angles(direct.rotation[None], truth.rotation[None])[0]) < 0.5
    plane_s, plane_t, _, _ = _scene(10.0, outlier_ratio=0.0)
    plane = align_sim3(plane_s, plane_t, AlignConfig(threshold=0.5))
    assert roll_uncertainty_deg(plane_t, plane) < 1  # spread over a plane: well fixed


def test_too_few_cameras():
    assert align_sim3(np.zeros((2, 3)), np.zeros((2, 3))) is None
    with pytest.raises(ValueError, match="expected both"):
        align_sim3(np.zeros((4, 2)), np.zeros((4, 2)))
