"""Image retrieval for pair selection: VLAD of the photos' SIFT features finds the photos of
the same place, on synthetic descriptors and on real photos whose order is shuffled."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from core.sfm.retrieval import (covered_cells, expanded, kmeans, match_coverage, most_similar, mutual_matches, nearest_word,
                                rerank_features, retrieval_pairs, root_sift, spatial_rerank, vlad, vocabulary)


def _places(n_places=6, photos_per_place=5, seed=0):
    """Descriptors ``[K, 128]`` uint8 of photos of ``n_places`` places: each place has its own
    200 local patterns, each photo sees a random 60 % of them with noise, plus clutter."""
    rng = np.random.default_rng(seed)
    shared = rng.gamma(1.0, 20.0, size=(64, 128))  # patterns every place has (sky, ground)
    photos, place = [], []
    for p in range(n_places):
        own = rng.gamma(1.0, 20.0, size=(200, 128))
        for _ in range(photos_per_place):
            seen = own[rng.random(200) < 0.6]
            clutter = shared[rng.integers(64, size=60)]
            d = np.vstack([seen, clutter]) + rng.normal(0, 6.0, size=(len(seen) + 60, 128))
            photos.append(np.clip(d, 0, 255).astype(np.uint8))
            place.append(p)
    order = rng.permutation(len(photos))  # file order says nothing
    return [photos[i] for i in order], np.array(place)[order]


def test_most_similar_equals_brute_force():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(30, 16))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    pairs = most_similar(v, 4)
    for i in range(30):
        sims = [(float(v[i] @ v[j]), j) for j in range(30) if j != i]
        want = {j for _, j in sorted(sims, reverse=True)[:4]}
        assert set(pairs[pairs[:, 0] == i, 1]) == want
    assert len(most_similar(v[:3], 10)) == 3 * 2  # at most N - 1 each


def test_query_expansion_averages_each_vector_with_its_most_similar():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(12, 8))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    got = expanded(v, 2)
    for i in range(12):
        others = sorted((j for j in range(12) if j != i), key=lambda j: -float(v[i] @ v[j]))[:2]
        want = v[i] + v[others].sum(0)
        np.testing.assert_allclose(got[i], want / np.linalg.norm(want), atol=1e-12)
    assert expanded(v, 0) is v


def test_kmeans_finds_separated_clusters_and_nearest_word_is_argmin():
    rng = np.random.default_rng(2)
    centres = rng.normal(0, 10, size=(5, 8))
    x = np.vstack([c + rng.normal(0, 0.1, size=(50, 8)) for c in centres])
    got = kmeans(x, 5, 10, seed=0)
    assert np.max(np.min(np.linalg.norm(centres[:, None] - got[None], axis=2), axis=1)) < 0.1
    brute = np.argmin(((x[:, None] - got[None]) ** 2).sum(-1), axis=1)
    assert np.array_equal(nearest_word(x, got, chunk=7), brute)


def test_vlad_retrieves_the_photos_of_the_same_place():
    photos, place = _places()
    desc = [root_sift(d) for d in photos]
    assert np.allclose(np.linalg.norm(desc[0], axis=1), 1.0, atol=1e-5)  # RootSIFT: unit L2
    words = vocabulary(desc, seed=0, words=32)
    v = np.array([vlad(d, words) for d in desc])
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
    pairs = most_similar(v, 4)  # 4 = the other photos of each place
    precision = np.mean(place[pairs[:, 0]] == place[pairs[:, 1]])
    assert precision >= 0.95, precision
    assert np.array_equal(v, np.array([vlad(d, vocabulary(desc, seed=0, words=32)) for d in desc]))  # seeded


def _unit(rng, n, d=16):
    x = rng.normal(size=(n, d))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_mutual_matches_equal_brute_force_nearest_neighbours_with_ratio_test():
    rng = np.random.default_rng(4)
    a, b = _unit(rng, 40), _unit(rng, 50)
    b[:25] = a[:25] + rng.normal(0, 0.05, size=(25, 16))  # 25 true matches, the rest random
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    ia, ib = mutual_matches(a, b, ratio=0.8)
    want = []
    for i in range(40):
        d = np.linalg.norm(b - a[i], axis=1)
        j = int(np.argmin(d))
        mutual = int(np.argmin(np.linalg.norm(a - b[j], axis=1))) == i
        if mutual and d[j] < 0.8 * np.sort(d)[1]:
            want.append((i, j))
    assert sorted(zip(ia.tolist(), ib.tolist())) == want
    assert sum(i == j for i, j in want) >= 23  # the true matches survive the noise
    assert len(mutual_matches(a, b[:1])[0]) == 0  # no second neighbour, no ratio test: nothing


def test_covered_cells_and_rerank_features_keep_the_largest_features_in_image_fractions():
    assert covered_cells(np.array([[0.01, 0.01], [0.1, 0.1], [0.99, 0.5], [1.0, 0.99]]), grid=6) == 3
    keypoints = np.array([[10.0, 20.0, 1, 0, 0, 1], [100.0, 50.0, 3, 0, 0, 3], [5.0, 5.0, 2, 0, 0, 2]])
    desc = np.eye(3, 128, dtype=np.float32)
    got_desc, xy = rerank_features(desc, keypoints, (200, 100), count=2)
    np.testing.assert_allclose(xy, [[0.5, 0.5], [0.025, 0.05]])  # scales 3 and 2, in that order
    np.testing.assert_array_equal(got_desc, desc[[1, 2]])
    none = rerank_features(np.zeros((0, 128), np.float32), np.zeros((0,)), (200, 100))  # no features
    assert none[0].shape == (0, 128) and none[1].shape == (0, 2)
    assert match_coverage(none, (got_desc, xy)) == 0.0


def test_spatial_rerank_prefers_matches_spread_over_the_view_to_more_matches_in_one_corner():
    """Photo 0 shares 40 features with photo 1, all in one corner of both, and 20 with photo 2
    spread over both views: by match count photo 1 comes first, by coverage photo 2. Photo 3
    shares nothing and stays last although VLAD lists it."""
    rng = np.random.default_rng(5)
    base = _unit(rng, 200, 32)
    corner = rng.uniform(0, 0.15, size=(40, 2))
    spread = rng.uniform(0, 1, size=(20, 2))
    f0 = (np.vstack([base[:40], base[40:60]]), np.vstack([corner, spread]))
    f1 = (np.vstack([base[:40], base[100:130]]), np.vstack([corner, rng.uniform(0, 1, size=(30, 2))]))
    f2 = (np.vstack([base[40:60], base[130:160]]), np.vstack([spread, rng.uniform(0, 1, size=(30, 2))]))
    f3 = (base[160:200], rng.uniform(0, 1, size=(40, 2)))
    features = [f0, f1, f2, f3]
    assert len(mutual_matches(f0[0], f1[0])[0]) == 40 and len(mutual_matches(f0[0], f2[0])[0]) == 20
    assert match_coverage(f0, f2) > match_coverage(f0, f1) > match_coverage(f0, f3)
    vectors = np.eye(4)  # VLAD says nothing: every photo is a candidate of every other
    pairs = spatial_rerank(vectors, features, k=2, shortlist=3)
    assert pairs[pairs[:, 0] == 0, 1].tolist() == [2, 1]
    assert len(pairs) == 4 * 2


def test_retrieval_pairs_of_real_photos_are_neighbours(herz_db):
    """Herz-Jesus-P8 is a strip of 8 photos: the 2 most similar of each photo are its
    neighbours along the strip (within two places) for nearly all of them."""
    names = sorted(herz_db.truth)
    order = np.random.default_rng(0).permutation(len(names))
    shuffled = [names[i] for i in order]
    pairs = retrieval_pairs(herz_db.database, shuffled, 2, seed=0)
    strip = np.array([names.index(n) for n in shuffled])
    gaps = np.abs(strip[pairs[:, 0]] - strip[pairs[:, 1]])
    assert len(pairs) == 16 and np.mean(gaps <= 2) >= 0.85, gaps


def test_view_overlap_of_nadir_cameras_over_a_plane_is_the_footprints_intersection():
    """Two nadir cameras 10 m over the ground, the second moved sideways by a quarter of the
    footprint, a third beyond it: overlap 1 with itself, 0.75 with the quarter move, 0 beyond."""
    from benchmarks.datasets import view_overlap
    from core.cameras import Camera

    w, h, f, alt = 64, 48, 32.0, 10.0
    footprint = w / f * alt  # metres the width sees
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    down = np.diag([1.0, -1.0, -1.0])  # camera z down onto the ground z = 0

    def nadir(x):
        T = np.eye(4)
        T[:3, :3] = down
        T[:3, 3] = -down @ np.array([x, 0.0, alt])
        return Camera(w, h, K, T)

    cams = [nadir(0.0), nadir(footprint / 4), nadir(1.5 * footprint)]
    depths = np.full((3, h, w), alt, np.float32)
    o = view_overlap(cams, depths, stride=2)
    np.testing.assert_allclose(o, [[1, 0.75, 0], [0.75, 1, 0], [0, 0, 1]], atol=0.02)
    depths[0, : h // 2] = 0.0  # sky (datagen's depth 0) in the top half: shares of the ground only
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no 0/0 from rays of length zero
        o = view_overlap(cams, depths, stride=2)
    np.testing.assert_allclose(o[0], [1, 0.75, 0], atol=0.02)


@pytest.fixture(scope="module")
def town(tmp_path_factory):
    """A datagen aerial town of 2 x 2 city blocks, 64 photos at 256 x 192 (the benchmarks'
    size: at 160 x 120 a photo has some 200 SIFT features, too few to tell places apart), with
    depth."""
    pytest.importorskip("bpy")
    from datagen import scene
    from datagen.config import Layout, SceneConfig

    cfg = SceneConfig(out=tmp_path_factory.mktemp("retrieval") / "town", layout=Layout.AERIAL, images=64,
                      resolution=256, samples=4, denoise=False, blocks=2, seed=0)
    assert scene.main(cfg, progress=False) == 0
    return cfg.out


def test_retrieval_recalls_the_photos_that_truly_overlap_in_a_rendered_town(town, tmp_path):
    """#15: the 20 photos retrieved for each photo contain the photos that share at least 30 %
    of the view with it (from the renderer's cameras and depth) with recall >= 0.9. On this
    small town (every photo has a median 27 such photos, so recall at 20 is nearly precision)
    VLAD alone gives 0.77; re-ranking its 40 most similar by the coverage of their matches
    gives 0.91 (a second town, seed 1: 0.85 and 0.94)."""
    from benchmarks.datasets import retrieval_recall, view_overlap
    from core.io.transforms import read_transforms
    from core.sfm.config import SfmConfig
    from core.sfm.inputs import find_photos
    from core.sfm.matching import extract
    from datagen.outputs import read_depth

    frames = read_transforms(town / "transforms.json")
    photos = find_photos(town / "images")
    by_name = {f.image_path.name: f for f in frames}
    extract(tmp_path / "database.db", photos, SfmConfig(images=photos.root, out=tmp_path / "unused", threads=2))
    pairs = retrieval_pairs(tmp_path / "database.db", photos.names, 20, seed=0)
    vlad_only = retrieval_pairs(tmp_path / "database.db", photos.names, 20, seed=0, shortlist=0)
    cams = [by_name[n].camera for n in photos.names]
    depths = np.array([read_depth(town / "depth" / f"{Path(n).stem}.exr") for n in photos.names])
    overlap = view_overlap(cams, depths)
    recall = retrieval_recall(pairs, overlap, 20, 0.3)
    before = retrieval_recall(vlad_only, overlap, 20, 0.3)
    guess = pairs.copy()  # the same number of pairs, partners at random: what the test must beat
    guess[:, 1] = np.random.default_rng(0).integers(len(cams), size=len(pairs))
    chance = retrieval_recall(guess, overlap, 20, 0.3)
    assert recall >= 0.9 and recall > before + 0.05 and chance < 0.45, (recall, before, chance)
