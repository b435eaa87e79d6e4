"""Pairs chosen from the recovered geometry (core/sfm/covisible.py), and the robust final
bundle adjustment of the adaptive merge: each against an independent reference
(pycolmap's own projection, a brute-force ranking, the true poses)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from core.sfm.covisible import (MIN_OVERLAP, best_new_pairs, covisible_pairs, model_cameras, observed_points,
                                view_overlap)
from core.sfm.poses import camera_poses, compare_poses


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """(true reconstruction, image names) of a 12-image synthetic scene that not every camera sees whole."""
    import pycolmap

    options = pycolmap.SyntheticDatasetOptions(
        num_rigs=1, num_cameras_per_rig=1, num_frames_per_rig=12, num_points3D=300,
        camera_model_id=pycolmap.CameraModelId.SIMPLE_PINHOLE, camera_params=[1280.0, 512.0, 384.0])
    pycolmap.set_random_seed(3)
    db = pycolmap.Database.open(str(tmp_path_factory.mktemp("covisible") / "database.db"))
    rec = pycolmap.synthesize_dataset(options, db)
    db.close()
    return rec, sorted(im.name for im in rec.images.values())


def _brute_overlap(rec, names, points, owner):
    """Overlap by pycolmap's Image.project_point, one point and camera at a time."""
    n = len(names)
    images = {im.name: im for im in rec.images.values()}
    out = np.zeros((n, n))
    for b, name in enumerate(names):
        im = images[name]
        cam = rec.cameras[im.camera_id]
        for a in range(n):
            mine = points[owner == a]
            if a == b or len(mine) == 0:
                continue
            inside = 0
            for X in mine:
                depth = (im.cam_from_world().matrix() @ np.append(X, 1.0))[2]
                uv = im.project_point(X)
                inside += depth > 0 and uv is not None and 0 <= uv[0] < cam.width and 0 <= uv[1] < cam.height
            out[a, b] = inside / len(mine)
    return out


def test_view_overlap_matches_pycolmap_projection(scene):
    rec, names = scene
    points, owner = observed_points(rec, names, samples=40, seed=0)
    assert np.bincount(owner, minlength=len(names)).max() <= 40
    overlap = view_overlap(points, owner, len(names), model_cameras(rec, names))
    np.testing.assert_allclose(overlap, _brute_overlap(rec, names, points, owner), atol=1e-12)
    assert overlap.max() > MIN_OVERLAP  # the scene has pairs worth proposing


def test_observed_points_are_the_images_own_points(scene):
    rec, names = scene
    points, owner = observed_points(rec, names, samples=10**6, seed=0)
    images = {im.name: im for im in rec.images.values()}
    for a, name in enumerate(names):
        own = {tuple(rec.points3D[p.point3D_id].xyz) for p in images[name].get_observation_points2D()}
        assert {tuple(x) for x in points[owner == a]} == own


def _brute_pairs(overlap, tried, per_image, min_overlap):
    tried = {tuple(sorted(p)) for p in tried.tolist()}
    out = set()
    for a in range(len(overlap)):
        candidates = [(overlap[a, b], b) for b in range(len(overlap))
                      if b != a and tuple(sorted((a, b))) not in tried]
        candidates.sort(key=lambda sb: (-sb[0], sb[1]))
        out |= {tuple(sorted((a, b))) for s, b in candidates[:per_image] if s > min_overlap}
    return out


@pytest.mark.parametrize("per_image", [1, 3, 20])
def test_best_new_pairs_matches_brute_force(per_image):
    rng = np.random.default_rng(per_image)
    overlap = rng.random((15, 15))
    tried = np.sort(rng.choice(15, size=(30, 2)), axis=1)
    tried = tried[tried[:, 0] != tried[:, 1]]
    pairs = best_new_pairs(overlap, tried, per_image, 0.4)
    assert {tuple(p) for p in pairs.tolist()} == _brute_pairs(overlap, tried, per_image, 0.4)
    assert len(pairs) == len({tuple(p) for p in pairs.tolist()}) and (pairs[:, 0] < pairs[:, 1]).all()


def test_covisible_pairs_proposes_exactly_the_untried_overlapping_pairs(scene):
    """With every pair tried but four, it proposes those of the four that overlap."""
    rec, names = scene
    points, owner = observed_points(rec, names, 300, 0)
    overlap = view_overlap(points, owner, len(names), model_cameras(rec, names))
    both = np.maximum(overlap, overlap.T)
    i, j = np.triu_indices(len(names), 1)
    order = np.argsort(-both[i, j])
    untried = {(int(i[k]), int(j[k])) for k in order[[0, 3, len(order) // 2, -1]]}
    tried = np.array([(a, b) for a, b in zip(i, j) if (a, b) not in untried])
    pairs, stats = covisible_pairs(rec, names, tried, per_image=len(names))
    expected = {p for p in untried if both[p] > MIN_OVERLAP}
    assert expected and {tuple(p) for p in pairs.tolist()} == expected
    assert stats["proposed"] == len(expected)


def _rotation_errors(rec, truth):
    return compare_poses(camera_poses(rec), camera_poses(truth))["rotation_deg"]


def test_robust_bundle_adjustment_resists_outlier_observations(scene):
    """A tenth of the observations moved 6 px off and the poses disturbed: the Cauchy BA
    lands far closer to the true poses than the squared loss."""
    import pycolmap

    from core.sfm.prior_ba import robust_bundle_adjustment

    truth, _ = scene
    rng = np.random.default_rng(0)
    disturbed = pycolmap.Reconstruction(truth)
    for im in disturbed.images.values():
        for p in im.points2D:
            if p.has_point3D() and rng.random() < 0.1:
                p.xy = p.xy + rng.choice([-6.0, 6.0], 2)
    for image_id in sorted(disturbed.images):
        frame = disturbed.frames[disturbed.images[image_id].frame_id]
        T = frame.rig_from_world.matrix()
        R = pycolmap.Rotation3d(rng.normal(0, 0.005, 3)).matrix() @ T[:, :3]
        frame.rig_from_world = pycolmap.Rigid3d(np.hstack([R, T[:, 3:] + rng.normal(0, 0.01, (3, 1))]))
    squared = pycolmap.Reconstruction(disturbed)
    options = pycolmap.BundleAdjustmentOptions()
    options.print_summary = False
    pycolmap.bundle_adjustment(squared, options)
    robust_bundle_adjustment(disturbed, 15)
    robust, plain = np.median(_rotation_errors(disturbed, truth)), np.median(_rotation_errors(squared, truth))
    assert robust < 0.5 * plain, (robust, plain)


def test_adaptive_rematches_pairs_its_model_says_overlap(herz_db, tmp_path):
    """Herz-Jesus with the matches of three overlapping pairs deleted: the co-visibility step
    proposes and re-verifies them, and every image is still within 1 degree."""
    import pycolmap

    from core.sfm.adaptive import map_adaptive
    from core.sfm.config import Method, SfmConfig
    from core.sfm.matching import matched_pairs, view_graph
    from core.sfm.report import Report

    db = tmp_path / "database.db"
    shutil.copy(herz_db.database, db)
    graph = view_graph(db, 15)
    order = np.argsort(-graph.inliers)
    drop = [tuple(graph.pairs[k]) for k in order[[2, 5, 8]]]
    database = pycolmap.Database.open(str(db))
    for a, b in drop:
        ida, idb = int(graph.image_ids[a]), int(graph.image_ids[b])
        database.delete_matches(ida, idb)
        database.delete_two_view_geometry(ida, idb)
    database.close()
    names = graph.names
    before = {tuple(p) for p in matched_pairs(db, names).tolist()}
    assert not set(drop) & before
    cfg = SfmConfig(images=herz_db.root, out=tmp_path / "out", method=Method.ADAPTIVE, threads=2,
                    cluster_size=5, overlap=0.4, covisible=3)
    report = Report()
    rec = map_adaptive(db, herz_db.root, names, {}, tmp_path / "work", cfg, report)
    assert report.stats["adaptive"]["covisible"]["proposed"] >= 1
    after = view_graph(db, 15)
    verified = {tuple(sorted(p)) for p in after.pairs.tolist()}
    assert set(drop) <= verified
    errors = compare_poses(camera_poses(rec), herz_db.truth)
    assert errors["registered"] == len(names) and np.max(errors["rotation_deg"]) < 1.0
