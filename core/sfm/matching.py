"""Features and verified matches in a COLMAP database (pycolmap, CPU): SIFT extraction,
matching of chosen pairs, two-view geometric verification, and the resulting view graph."""

from __future__ import annotations

import contextlib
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
    pairs_file = work / "pairs.txt"
    with _plain_names(db_path, names) as plain:  # COLMAP's pairs file is split on whitespace
        pairs_file.write_text("".join(f"{plain[i]} {plain[j]}\n" for i, j in pairs), encoding="utf-8")
        _match_file(db_path, pairs_file, cfg)


@contextlib.contextmanager
def _plain_names(db_path: Path, names: list[str]):
    """``names`` as the pairs file can hold them: photos whose names contain whitespace are
    renamed in the database to an alias for the matching, and named back afterwards."""
    import pycolmap

    plain = list(names)
    renamed = {}
    db = pycolmap.Database.open(str(db_path))
    try:
        for k, name in enumerate(names):
            if any(c.isspace() for c in name):
                image = db.read_image_with_name(name)
                plain[k] = renamed[name] = f"tessera-alias-{image.image_id}{Path(name).suffix.replace(' ', '')}"
                image.name = plain[k]
                db.update_image(image)
    finally:
        db.close()
    try:
        yield plain
    finally:
        db = pycolmap.Database.open(str(db_path))
        try:
            for name, alias in renamed.items():
                image = db.read_image_with_name(alias)
                image.name = name
                db.update_image(image)
        finally:
            db.close()


def _match_file(db_path: Path, pairs_file: Path, cfg: SfmConfig) -> None:
    import pycolmap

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
