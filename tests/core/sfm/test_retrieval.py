"""Image retrieval for pair selection: VLAD of the photos' SIFT features finds the photos of
the same place, on synthetic descriptors and on real photos whose order is shuffled."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from core.sfm.retrieval import expanded, kmeans, most_similar, nearest_word, retrieval_pairs, root_sift, vlad, vocabulary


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
    """#15: the 20 most similar photos by VLAD contain the photos that share at least 30 % of
    the view with it (from the renderer's cameras and depth). #15 asks for recall >= 0.9; on
    this small town (every photo has a median 27 such photos) it is 0.77, where matching every
    pair's descriptors and ranking by match count reaches 0.85 and 64 words without query
    expansion 0.70: the floor below guards that, the target stays open."""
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
    cams = [by_name[n].camera for n in photos.names]
    depths = np.array([read_depth(town / "depth" / f"{Path(n).stem}.exr") for n in photos.names])
    overlap = view_overlap(cams, depths)
    recall = retrieval_recall(pairs, overlap, 20, 0.3)
    guess = pairs.copy()  # the same number of pairs, partners at random: what the test must beat
    guess[:, 1] = np.random.default_rng(0).integers(len(cams), size=len(pairs))
    chance = retrieval_recall(guess, overlap, 20, 0.3)
    assert recall >= 0.75 and chance < 0.45, (recall, chance)
