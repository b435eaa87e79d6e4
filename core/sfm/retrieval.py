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
neighbours, ratio 0.8) and ranking by match count gives 0.92 (not a ceiling: ranking by what
the matches cover, below, does better).
Memory: one ``WORDS x 128`` float32 vector per photo (256 KB; 1000 photos 256 MB).

Then spatial re-ranking (in the spirit of Philbin et al., CVPR 2007): each photo's
``SHORTLIST x k`` most similar by VLAD are matched on their ``RERANK_FEATURES`` largest-scale
features (mutual nearest neighbours passing Lowe's ratio test) and re-ranked by how much of
both photos the matches cover (distinct cells of a ``GRID x GRID`` grid, summed over the two
photos). A global descriptor scores what two photos have in common against everything else
in them; the coverage of their matches measures the shared part of the view itself, which is
what "overlap" means. Measured on two 64-photo datagen towns (seeds 0 and 1) at k = 20:
VLAD with expansion 0.773 / 0.846, ranking the shortlist by match count 0.876 / 0.908, by
coverage 0.909 / 0.936 (see ``tests/core/sfm/test_retrieval.py``); on 180 photos of a 3 x 3
town (4 render samples, seed 0) VLAD 0.844, re-ranked 0.921; about 0.6 ms a candidate pair.
Memory: ``RERANK_FEATURES x 128`` float32 per photo (200 KB; 1000 photos 200 MB).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

WORDS = 512  # visual words: VLAD dimension 512 x 128
EXPANSION = 2  # query expansion: each vector averaged with its 2 most similar
SAMPLE_PER_IMAGE = 200  # descriptors per photo for the vocabulary
SAMPLE_MAX = 40_000  # descriptors in all for the vocabulary
KMEANS_ITERATIONS = 12
SHORTLIST = 2  # VLAD candidates per photo re-ranked by matching, in multiples of k
RERANK_FEATURES = 400  # largest-scale features per photo matched in re-ranking
RATIO = 0.8  # Lowe's ratio test for the re-ranking matches
GRID = 6  # cells per image side counted by the coverage score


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


def keypoint_scale(keypoints: np.ndarray) -> np.ndarray:
    """Scale ``[K]`` of COLMAP keypoints ``[K, 6]`` (x, y, affine a11 a12 a21 a22: the root of
    the affine determinant) or ``[K, 4]`` (x, y, scale, orientation)."""
    k = np.asarray(keypoints, np.float64)
    if k.shape[1] >= 6:
        return np.sqrt(np.abs(k[:, 2] * k[:, 5] - k[:, 3] * k[:, 4]))
    return k[:, 2] if k.shape[1] >= 3 else np.ones(len(k))


def rerank_features(desc: np.ndarray, keypoints: np.ndarray, size: tuple[int, int],
                    count: int = RERANK_FEATURES) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` largest-scale features of one photo: RootSIFT ``[F, 128]`` float32 and
    positions ``[F, 2]`` as fractions of the image (x / width, y / height), for re-ranking."""
    if len(desc) == 0:  # a photo without features matches nothing
        return np.zeros((0, desc.shape[-1] if desc.ndim == 2 else 128), np.float32), np.zeros((0, 2))
    keep = np.argsort(-keypoint_scale(keypoints), kind="stable")[:count]
    xy = np.asarray(keypoints, np.float64)[keep, :2] / np.array(size, np.float64)
    return np.ascontiguousarray(desc[keep], np.float32), xy


def mutual_matches(a: np.ndarray, b: np.ndarray, ratio: float = RATIO) -> tuple[np.ndarray, np.ndarray]:
    """Matches between unit descriptors ``a [Fa, D]`` and ``b [Fb, D]``: indices ``(ia, ib)``
    of mutual nearest neighbours whose distance is below ``ratio`` times the distance from
    ``a``'s feature to its second nearest in ``b``."""
    if len(a) == 0 or len(b) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    sim = a @ b.T  # [Fa, Fb] cosines
    best = sim.argmax(1)
    ia = np.nonzero(sim.argmax(0)[best] == np.arange(len(a)))[0]
    rows = sim[ia]  # [M, Fb] the mutual ones
    first = rows[np.arange(len(ia)), best[ia]]
    rows[np.arange(len(ia)), best[ia]] = -np.inf
    dist = np.sqrt(np.maximum(2.0 - 2.0 * np.stack([first, rows.max(1)], axis=1), 0.0))  # [M, 2]
    ia = ia[dist[:, 0] < ratio * dist[:, 1]]
    return ia, best[ia]


def covered_cells(xy: np.ndarray, grid: int = GRID) -> int:
    """Distinct cells of a ``grid x grid`` partition of the image holding positions ``xy [M, 2]``
    (fractions of the image)."""
    cell = np.clip((np.asarray(xy) * grid).astype(np.int64), 0, grid - 1)
    return len(np.unique(cell[:, 0] * grid + cell[:, 1]))


def match_coverage(fa: tuple[np.ndarray, np.ndarray], fb: tuple[np.ndarray, np.ndarray]) -> float:
    """Re-ranking score of two photos' ``rerank_features``: the grid cells their matches cover
    in both photos, the match count (/ 1000) breaking ties."""
    ia, ib = mutual_matches(fa[0], fb[0])
    return covered_cells(fa[1][ia]) + covered_cells(fb[1][ib]) + 1e-3 * len(ia)


def spatial_rerank(vectors: np.ndarray, features: list, k: int, shortlist: int) -> np.ndarray:
    """Pairs ``[N * k', 2]``: each photo with the ``k`` of its candidates (its ``shortlist``
    most similar by ``vectors [N, D]``, and the photos that have it in theirs) whose matches
    cover most of both photos (``match_coverage`` of ``features``, one per photo)."""
    n = len(vectors)
    candidates = most_similar(vectors, shortlist)
    candidates = np.unique(np.sort(candidates, axis=1), axis=0)  # [P, 2] i < j
    score = np.full((n, n), -np.inf)
    for i, j in candidates:
        score[i, j] = score[j, i] = match_coverage(features[i], features[j])
    k = min(k, n - 1)
    out = []
    for i in range(n):
        known = np.nonzero(np.isfinite(score[i]))[0]
        best = known[np.argsort(-score[i, known], kind="stable")[:k]]
        out.append(np.stack([np.full(len(best), i), best], axis=1))
    return np.concatenate(out).astype(np.int64) if out else np.zeros((0, 2), np.int64)


def read_descriptors(db_path: Path, names: list[str]):
    """RootSIFT descriptors ``[K_i, 128]`` of each photo of ``names``, read from the database
    one photo at a time (a generator: all of them would not fit in memory for large sets)."""
    for desc, _, _ in read_features(db_path, names, keypoints=False):
        yield desc


def read_features(db_path: Path, names: list[str], keypoints: bool = True):
    """Per photo of ``names``, read one at a time: RootSIFT ``[K, 128]``, COLMAP keypoints
    ``[K, 6]`` (or ``[K, 4]``) and the image size ``(width, height)`` (both None without
    ``keypoints``)."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        for name in names:
            image = db.read_image_with_name(name)
            desc = root_sift(np.asarray(db.read_descriptors(image.image_id).data))
            if not keypoints:
                yield desc, None, None
                continue
            camera = db.read_camera(image.camera_id)
            yield desc, np.asarray(db.read_keypoints(image.image_id)), (camera.width, camera.height)
    finally:
        db.close()


def retrieval_pairs(db_path: Path, names: list[str], k: int, seed: int = 0,
                    shortlist: int = SHORTLIST) -> np.ndarray:
    """Each photo of ``names`` with its ``k`` most similar: pairs ``[M, 2]`` of indices into
    ``names`` (not deduplicated). Two passes over the database: the vocabulary from a sample,
    then one VLAD vector and the re-ranking features per photo; VLAD after query expansion
    proposes ``shortlist x k`` candidates per photo, ``spatial_rerank`` keeps ``k`` (with
    ``shortlist`` 0, VLAD's ``k`` most similar are kept as they are)."""
    words = vocabulary(read_descriptors(db_path, names), seed, count=len(names))
    vectors, features = [], []
    for desc, keypoints, size in read_features(db_path, names):
        vectors.append(vlad(desc, words))
        features.append(rerank_features(desc, keypoints, size))
    vectors = expanded(np.array(vectors, np.float32))
    if shortlist <= 0:
        return most_similar(vectors, k)
    return spatial_rerank(vectors, features, k, shortlist * k)
