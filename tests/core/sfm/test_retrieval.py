"""Image retrieval for pair selection: VLAD of the photos' SIFT features finds the photos of
the same place, on synthetic descriptors and on real photos whose order is shuffled."""

from __future__ import annotations

import numpy as np

from core.sfm.retrieval import kmeans, most_similar, nearest_word, retrieval_pairs, root_sift, vlad, vocabulary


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
