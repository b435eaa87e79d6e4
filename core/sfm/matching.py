"""Features and verified matches in a COLMAP database (pycolmap, CPU): SIFT extraction,
matching of chosen pairs, two-view geometric verification, and the resulting view graph."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import SfmConfig
from .inputs import Photos


@dataclass
class ViewGraph:
    """Verified image pairs of a database."""

    image_ids: np.ndarray  # [N] database image ids
    names: list[str]  # [N] image names
    pairs: np.ndarray  # [M, 2] indices into image_ids
    inliers: np.ndarray  # [M] verified matches per pair


def extract(db_path: Path, photos: Photos, cfg: SfmConfig) -> None:
    """SIFT features of every usable photo into a new database at ``db_path``."""
    import pycolmap

    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = cfg.camera_model
    options = pycolmap.FeatureExtractionOptions()
    options.num_threads = cfg.threads
    options.max_image_size = cfg.max_image_size
    options.sift.max_num_features = cfg.max_features
    mode = pycolmap.CameraMode.SINGLE if cfg.single_camera else pycolmap.CameraMode.AUTO
    pycolmap.extract_features(db_path, photos.root, image_names=photos.names, camera_mode=mode,
                              reader_options=reader, extraction_options=options, device=pycolmap.Device.cpu)


def match(db_path: Path, names: list[str], pairs: np.ndarray, work: Path, cfg: SfmConfig) -> None:
    """Match and verify the image pairs ``[M, 2]`` (indices into ``names``)."""
    import pycolmap

    pairs_file = work / "pairs.txt"
    pairs_file.write_text("".join(f"{names[i]} {names[j]}\n" for i, j in pairs))
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = cfg.threads
    verification = pycolmap.TwoViewGeometryOptions()
    verification.min_num_inliers = cfg.min_inliers
    pairing = pycolmap.ImportedPairingOptions(match_list_path=str(pairs_file))
    pycolmap.match_image_pairs(db_path, matching_options=matching, pairing_options=pairing,
                               verification_options=verification, device=pycolmap.Device.cpu)


def view_graph(db_path: Path, min_inliers: int = 1) -> ViewGraph:
    """The verified pairs of a database with at least ``min_inliers`` inlier matches."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        images = sorted(db.read_all_images(), key=lambda im: im.image_id)
        pair_ids, counts = db.read_two_view_geometry_num_inliers()
    finally:
        db.close()
    ids = np.array([im.image_id for im in images], np.int64)
    index = {int(i): k for k, i in enumerate(ids)}
    pairs, inliers = [], []
    for pid, n in zip(pair_ids, counts):
        a, b = pycolmap.pair_id_to_image_pair(pid)
        if n >= min_inliers and a in index and b in index:
            pairs.append((index[a], index[b]))
            inliers.append(n)
    return ViewGraph(ids, [im.name for im in images], np.array(pairs, np.int64).reshape(-1, 2),
                     np.array(inliers, np.int64))


def matched_pairs(db_path: Path, names: list[str]) -> np.ndarray:
    """Pairs ``[K, 2]`` (indices into ``names``) that the database holds matches for, verified
    or not: the pairs tried already."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        id_to_name = {im.image_id: im.name for im in db.read_all_images()}
        pair_ids, _ = db.read_num_matches()
    finally:
        db.close()
    index = {n: k for k, n in enumerate(names)}
    pairs = []
    for pid in pair_ids:
        a, b = (id_to_name.get(i) for i in pycolmap.pair_id_to_image_pair(pid))
        if a in index and b in index:
            pairs.append((index[a], index[b]))
    return np.array(pairs, np.int64).reshape(-1, 2)


def database_stats(db_path: Path) -> dict:
    """Counts for the report: images, keypoints, matched and verified pairs."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        return {"images": db.num_images(), "keypoints": db.num_keypoints(),
                "matched_pairs": db.num_matched_image_pairs(),
                "verified_pairs": db.num_verified_image_pairs()}
    finally:
        db.close()
