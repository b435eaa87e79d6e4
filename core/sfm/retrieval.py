"""Image retrieval for pair selection without position priors: a VLAD descriptor per photo
built from the SIFT features SfM has already extracted, and each photo's most similar photos
as candidate pairs.

VLAD (Jégou et al., CVPR 2010) with the usual refinements: RootSIFT input (Arandjelović &
Zisserman, 2012), residuals summed per visual word, intra-normalised per word (Arandjelović
& Zisserman, 2013), signed square root, L2, then average query expansion (Chum et al., ICCV
2007): each photo's vector is averaged with its ``EXPANSION`` most similar before ranking.
The vocabulary is k-means on a sample of the photos' own descriptors (seeded), so nothing is
shipped or fetched. numpy only; the database is read through pycolmap.

Measured on 180 datagen aerial photos at 256 x 192 (recall at 20 of the photos sharing >= 30 %
of the view, ``benchmarks.datasets.retrieval_recall``): 64 words 0.79, 256 words 0.86, 512
words 0.89, with the expansion 0.90; matching every pair's descriptors (mutual nearest
neighbours, ratio 0.8) and ranking by match count, the ceiling of appearance, gives 0.92.
Memory: one ``WORDS x 128`` float32 vector per photo (256 KB; 1000 photos 256 MB).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

WORDS = 512  # visual words: VLAD dimension 512 x 128
EXPANSION = 2  # query expansion: each vector averaged with its 2 most similar
SAMPLE_PER_IMAGE = 200  # descriptors per photo for the vocabulary
SAMPLE_MAX = 40_000  # descriptors in all for the vocabulary
KMEANS_ITERATIONS = 12


def root_sift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT ``[K, 128]`` float32 of SIFT descriptors ``[K, 128]`` (uint8 or float):
    L1-normalised, then the square root (Hellinger kernel as a dot product)."""
    d = np.asarray(desc, np.float32)
    return np.sqrt(d / np.maximum(d.sum(1, keepdims=True), 1e-12))


def nearest_word(desc: np.ndarray, words: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """Index ``[K]`` of the nearest of ``words [W, D]`` for each of ``desc [K, D]``."""
    out = np.empty(len(desc), np.int64)
    w2 = (words ** 2).sum(1)
    for s in range(0, len(desc), chunk):
        out[s:s + chunk] = np.argmin(w2[None] - 2.0 * desc[s:s + chunk] @ words.T, axis=1)
    return out


def kmeans(x: np.ndarray, k: int, iterations: int, seed: int) -> np.ndarray:
    """``k`` centres ``[k, D]`` of ``x [N, D]``: k-means++ seeding, then Lloyd iterations
    (an emptied centre is moved to a random point)."""
    rng = np.random.default_rng(seed)
    k = min(k, len(x))
    centres = [x[rng.integers(len(x))]]
    d2 = ((x - centres[0]) ** 2).sum(1)
    for _ in range(1, k):
        centres.append(x[rng.choice(len(x), p=d2 / d2.sum())] if d2.sum() > 0 else x[rng.integers(len(x))])
        d2 = np.minimum(d2, ((x - centres[-1]) ** 2).sum(1))
    c = np.array(centres)
    for _ in range(iterations):
        label = nearest_word(x, c)
        counts = np.bincount(label, minlength=k)
        sums = np.zeros_like(c)
        np.add.at(sums, label, x)
        empty = counts == 0
        c = np.where(empty[:, None], x[rng.integers(len(x), size=k)], sums / np.maximum(counts, 1)[:, None])
    return c


def vocabulary(descriptors, seed: int = 0, words: int = WORDS, count: int | None = None) -> np.ndarray:
    """Visual words ``[W, 128]`` from a seeded sample of every photo's RootSIFT descriptors
    (``descriptors``: a list, or an iterable of ``count`` arrays read one at a time)."""
    rng = np.random.default_rng(seed)
    n = len(descriptors) if count is None else count
    per = max(1, min(SAMPLE_PER_IMAGE, SAMPLE_MAX // max(1, n)))
    sample = [d[rng.choice(len(d), size=min(per, len(d)), replace=False)] for d in descriptors if len(d)]
    return kmeans(np.concatenate(sample), words, KMEANS_ITERATIONS, seed)


def vlad(desc: np.ndarray, words: np.ndarray) -> np.ndarray:
    """VLAD vector ``[W * D]`` (unit length; zero for a photo without features) of one photo's
    RootSIFT ``desc [K, D]``."""
    v = np.zeros_like(words)
    if len(desc):
        label = nearest_word(desc, words)
        np.add.at(v, label, desc - words[label])
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)  # intra-normalisation
    v = np.sign(v) * np.sqrt(np.abs(v))
    v = v.ravel()
    return v / max(float(np.linalg.norm(v)), 1e-12)


def most_similar(vectors: np.ndarray, k: int) -> np.ndarray:
    """Pairs ``[N * k', 2]``: each row of ``vectors [N, D]`` (unit length) with its ``k'`` =
    min(k, N - 1) most similar others by dot product."""
    n = len(vectors)
    k = min(k, n - 1)
    if k <= 0:
        return np.zeros((0, 2), np.int64)
    sim = vectors @ vectors.T
    np.fill_diagonal(sim, -np.inf)
    nn = np.argpartition(-sim, k - 1, axis=1)[:, :k]
    return np.stack([np.repeat(np.arange(n), k), nn.ravel()], axis=1).astype(np.int64)


def expanded(vectors: np.ndarray, n: int = EXPANSION) -> np.ndarray:
    """Average query expansion of unit ``vectors [N, D]``: each replaced by the normalised sum
    of itself and its ``n`` most similar others."""
    if n <= 0 or len(vectors) < 2:
        return vectors
    n = min(n, len(vectors) - 1)
    sim = vectors @ vectors.T
    np.fill_diagonal(sim, np.inf)  # itself first
    order = np.argpartition(-sim, n, axis=1)[:, :n + 1]
    out = vectors[order].sum(1)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def read_descriptors(db_path: Path, names: list[str]):
    """RootSIFT descriptors ``[K_i, 128]`` of each photo of ``names``, read from the database
    one photo at a time (a generator: all of them would not fit in memory for large sets)."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        for name in names:
            image = db.read_image_with_name(name)
            yield root_sift(np.asarray(db.read_descriptors(image.image_id).data))
    finally:
        db.close()


def retrieval_pairs(db_path: Path, names: list[str], k: int, seed: int = 0) -> np.ndarray:
    """Each photo of ``names`` with its ``k`` most similar by VLAD: pairs ``[M, 2]`` of indices
    into ``names`` (not deduplicated). Two passes over the database: the vocabulary from a
    sample, then one VLAD vector per photo; ranked after query expansion."""
    words = vocabulary(read_descriptors(db_path, names), seed, count=len(names))
    vectors = np.array([vlad(d, words) for d in read_descriptors(db_path, names)], np.float32)
    return most_similar(expanded(vectors), k)
