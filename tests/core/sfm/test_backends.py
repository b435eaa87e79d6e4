"""Each mapping backend registers every image, within a rotation tolerance of the truth
(after aligning to the true camera centres): on pycolmap's synthetic dataset and on real
photos (Herz-Jesus-P8 at 320 pixels)."""

from __future__ import annotations

import numpy as np
import pytest

from core.sfm.adaptive import map_adaptive
from core.sfm.config import Guide, Method, SfmConfig
from core.sfm.mapping import MapperConfig, map_global, map_hierarchical, map_incremental
from core.sfm.poses import camera_poses, compare_poses
from core.sfm.report import Report

MAPPER = MapperConfig(threads=2, min_inliers=15, seed=0)


def _map(method: Method, scene, work, **adaptive):
    if method is Method.INCREMENTAL:
        return map_incremental(scene.database, scene.root, work, MAPPER), None
    if method is Method.GLOBAL:
        return map_global(scene.database, scene.root, work, MAPPER), None
    if method is Method.HIERARCHICAL:
        return map_hierarchical(scene.database, scene.root, work, MAPPER, workers=1,
                                cluster_size=adaptive.get("cluster_size", 40)), None
    priors = adaptive.pop("priors", {})
    cfg = SfmConfig(images=scene.root, out=work / "out", method=method, threads=2, **adaptive)
    report = Report()
    return map_adaptive(scene.database, scene.root, sorted(scene.truth), priors, work, cfg, report), report


def _check(rec, scene, max_rotation_deg: float, max_center: float):
    errors = compare_poses(camera_poses(rec), scene.truth)
    assert errors["registered"] == len(scene.truth)
    assert np.max(errors["rotation_deg"]) < max_rotation_deg, errors["rotation_deg"]
    assert np.max(errors["center"]) < max_center, errors["center"]


@pytest.mark.parametrize("method", list(Method))
def test_synthetic(method, synthetic, tmp_path):
    rec, report = _map(method, synthetic, tmp_path, cluster_size=6, overlap=0.4)
    spread = np.median(np.linalg.norm(np.array(list(synthetic.centers.values())), axis=1))
    _check(rec, synthetic, 0.5, 0.01 * spread)
    if report is not None:  # the adaptive pipeline really used several aligned clusters
        clusters = report.stats["adaptive"]["clusters"]
        assert len(clusters) >= 2 and all(c["aligned_by"] for c in clusters)


def test_adaptive_without_priors_guides_with_every_image(synthetic, tmp_path):
    """No priors, global guidance asked for: a guidance subset (6 of 16) is not taken, the
    global mapper sees them all."""
    rec, report = _map(Method.ADAPTIVE, synthetic, tmp_path, cluster_size=6, overlap=0.4, guidance_max=6,
                       guidance=Guide.GLOBAL)
    spread = np.median(np.linalg.norm(np.array(list(synthetic.centers.values())), axis=1))
    _check(rec, synthetic, 0.5, 0.01 * spread)
    stats = report.stats["adaptive"]
    assert stats["guidance_images"] == 16 and all(c["aligned_by"].startswith("guidance") for c in stats["clusters"])


def test_a_fragment_of_a_guidance_is_dropped():
    from core.sfm.adaptive import trusted_poses

    poses = {f"{i}": np.eye(4) for i in range(6)}
    assert trusted_poses(poses, 1000) == {}  # 6 of 1000: clusters chain (or priors place them) instead
    assert trusted_poses(poses, 10) is poses


def test_guidance_subset_spreads_over_the_priors():
    from core.sfm.adaptive import guidance_subset

    names = [f"{i:03d}" for i in range(100)]
    grid = {n: np.array([i % 10, i // 10, 0.0]) for i, n in enumerate(names)}  # 10 x 10 positions
    subset = guidance_subset(names, grid, 9)
    pts = np.array([grid[n] for n in subset])
    nearest = [np.min(np.linalg.norm(pts - p, axis=1)) for p in grid.values()]
    assert len(subset) == 9 and max(nearest) <= 3.0  # every camera near a chosen one
    assert guidance_subset(names, grid, 0) is None and guidance_subset(names[:5], grid, 9) is None
    assert guidance_subset(names, {}, 10) is None  # no priors: every image


@pytest.mark.parametrize("guide", [Guide.AUTO, Guide.GLOBAL])
def test_adaptive_without_guidance_chains_clusters(guide, synthetic, tmp_path, monkeypatch):
    """No priors and the default guidance: the global mapper is not run; or it is asked for
    and fails. Either way the clusters are chained through their overlaps."""
    import core.sfm.adaptive as adaptive

    calls = []
    monkeypatch.setattr(adaptive, "map_global", lambda *a, **k: calls.append(a))
    rec, report = _map(Method.ADAPTIVE, synthetic, tmp_path, cluster_size=6, overlap=0.4, guidance=guide)
    assert len(calls) == (guide is Guide.GLOBAL)
    via = [c["aligned_by"] for c in report.stats["adaptive"]["clusters"]]
    assert report.stats["adaptive"]["guidance"] == "none" and "reference" in via
    assert all(v.startswith("chain") for v in via if v != "reference")
    spread = np.median(np.linalg.norm(np.array(list(synthetic.centers.values())), axis=1))
    _check(rec, synthetic, 0.5, 0.01 * spread)


@pytest.mark.parametrize("method", list(Method))
def test_real_photos(method, herz_db, tmp_path):
    rec, _ = _map(method, herz_db, tmp_path, cluster_size=4, overlap=0.5)
    _check(rec, herz_db, 1.0, 0.1)  # metres; the scene spans about 10 m


def test_adaptive_with_priors_only_in_a_process_pool(synthetic, tmp_path, monkeypatch):
    """Noisy position priors as the only guidance; clusters mapped by two worker processes."""
    import core.sfm.adaptive as adaptive

    monkeypatch.setattr(adaptive, "map_global", lambda *a, **k: None)
    rng = np.random.default_rng(0)
    spread = np.median(np.linalg.norm(np.array(list(synthetic.centers.values())), axis=1))
    priors = {n: c + rng.normal(0, 0.01 * spread, 3) for n, c in synthetic.centers.items()}
    rec, report = _map(Method.ADAPTIVE, synthetic, tmp_path, cluster_size=6, overlap=0.4, workers=2,
                       priors=priors)
    stats = report.stats["adaptive"]
    assert stats["guidance"] == "priors"
    assert all(c["aligned_by"].startswith("guidance") for c in stats["clusters"])
    _check(rec, synthetic, 0.5, 0.01 * spread)


def test_cluster_worker_retries_a_locked_database(monkeypatch):
    """Workers opening the shared database at once can find it locked (seen in CI)."""
    import core.sfm.clusters as clusters

    monkeypatch.setattr(clusters.time, "sleep", lambda s: None)
    calls = []

    def flaky():
        calls.append(1)
        if len(calls) < 3:
            raise RuntimeError("No registered database factory succeeded.")
        return "model"

    assert clusters._retry_locked(flaky, index=1) == "model" and len(calls) == 3
    with pytest.raises(RuntimeError, match="other"):
        clusters._retry_locked(lambda: (_ for _ in ()).throw(RuntimeError("other failure")), index=0)


def test_completion_registers_an_image_the_merge_lost(synthetic, tmp_path):
    """An image missing from the merged model is registered into it (COLMAP's mapper
    continuing from the model), at its true pose."""
    from core.sfm.adaptive import complete

    rec = map_incremental(synthetic.database, synthetic.root, tmp_path / "full", MAPPER)
    lost = sorted(rec.images)[5]
    name = rec.images[lost].name
    rec.deregister_frame(rec.images[lost].frame_id)
    assert name not in camera_poses(rec)
    done = complete(synthetic.database, synthetic.root, rec, tmp_path / "completion", MAPPER)
    assert name in camera_poses(done)
    _check(done, synthetic, 0.5, 0.01 * np.median(np.linalg.norm(np.array(list(synthetic.centers.values())), axis=1)))


def test_odd_focal_lengths_mark_a_cluster_broken():
    from types import SimpleNamespace

    from core.sfm.adaptive import odd_intrinsics

    def rec(*focals):  # camera id -> focal length
        cams = {i: SimpleNamespace(mean_focal_length=lambda f=f: f) for i, f in enumerate(focals, 1)}
        return SimpleNamespace(cameras=cams)

    assert odd_intrinsics({0: rec(200.0), 1: rec(201.0), 2: rec(1413.0), 3: rec(199.5)}) == {2}
    assert odd_intrinsics({0: rec(200.0), 1: rec(215.0), 2: rec(190.0)}) == set()  # within 10 %
    assert odd_intrinsics({0: rec(200.0), 1: rec(1413.0)}) == set()  # two: no majority to tell
    assert odd_intrinsics({0: rec(200.0, 50.0), 1: rec(201.0), 2: rec(202.0, 300.0)}) == set()


def test_a_cluster_with_a_wrong_focal_length_is_mapped_again_with_the_others(synthetic, tmp_path, monkeypatch):
    """No priors, no guidance: one cluster's self-calibration is broken (its focal length set
    5x too long, as a real run on 200 shuffled aerial photos had it at 7x). It is rejected,
    mapped again keeping the largest good cluster's intrinsics, and every camera comes out right."""
    import pycolmap

    import core.sfm.adaptive as adaptive

    mapped, original = [], adaptive.map_clusters

    def map_clusters(tasks, workers, tick=None):
        results = original(tasks, workers, tick)
        mapped.append(tasks)
        for t, r in zip(tasks, results):
            if r.index == 1 and not t.out.name.endswith("_retry"):
                rec = pycolmap.Reconstruction(str(r.model))
                for camera in rec.cameras.values():
                    camera.params = [5 * camera.params[0], *camera.params[1:]]
                rec.write(str(r.model))
        return results

    monkeypatch.setattr(adaptive, "map_clusters", map_clusters)
    rec, report = _map(Method.ADAPTIVE, synthetic, tmp_path, cluster_size=5, overlap=0.4)
    stats = report.stats["adaptive"]
    assert len(stats["clusters"]) >= 3 and stats["retried"] == 1
    assert [t.index for t in mapped[1]] == [1] and not mapped[1][0].mapper.refine_intrinsics
    spread = np.median(np.linalg.norm(np.array(list(synthetic.centers.values())), axis=1))
    _check(rec, synthetic, 0.5, 0.01 * spread)
