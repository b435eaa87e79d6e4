"""Small SfM scenes shared by the tests of one session (each built once).

- ``synthetic``: pycolmap's synthetic dataset (features, matches and two-view geometries in
  a database, plus the true reconstruction; no images), with 2D noise.
- ``herz_photos``: the Strecha Herz-Jesus-P8 photos downscaled to 320 pixels, with their
  true poses (skips when ../shared/data is absent).
- ``herz_db``: those photos' features and verified matches, for the mapping backends.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SHARED_DATA

HERZ = SHARED_DATA / "strecha" / "Herz-Jesus-P8"


@dataclass
class MappedScene:
    root: Path  # image folder (synthetic: empty)
    database: Path
    truth: dict[str, np.ndarray]  # name -> true cam_from_world [4, 4]
    centers: dict[str, np.ndarray]  # name -> true camera centre [3]


def _truth(poses: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {n: -T[:3, :3].T @ T[:3, 3] for n, T in poses.items()}


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory) -> MappedScene:
    import pycolmap

    from core.sfm.poses import camera_poses

    root = tmp_path_factory.mktemp("synthetic")
    options = pycolmap.SyntheticDatasetOptions(
        num_rigs=1, num_cameras_per_rig=1, num_frames_per_rig=16, num_points3D=400,
        camera_model_id=pycolmap.CameraModelId.SIMPLE_PINHOLE, camera_params=[1280.0, 512.0, 384.0])
    pycolmap.set_random_seed(0)
    db = pycolmap.Database.open(str(root / "database.db"))
    truth = pycolmap.synthesize_dataset(options, db)
    noise = pycolmap.SyntheticNoiseOptions(point2D_stddev=0.5)
    pycolmap.synthesize_noise(noise, truth, db)
    db.close()
    poses = camera_poses(truth)
    return MappedScene(root, root / "database.db", poses, _truth(poses))


@pytest.fixture(scope="session")
def herz_photos(tmp_path_factory) -> tuple[Path, dict[str, np.ndarray]]:
    from benchmarks.datasets import downscale_photos, read_strecha_poses

    if not HERZ.is_dir():
        pytest.skip("reference data ../shared/data/strecha/Herz-Jesus-P8 is absent")
    root = tmp_path_factory.mktemp("herz") / "images"
    downscale_photos(HERZ / "images", root, 320)
    return root, read_strecha_poses(HERZ / "gt_dense_cameras")


@pytest.fixture(scope="session")
def herz_db(herz_photos, tmp_path_factory) -> MappedScene:
    from core.sfm.config import SfmConfig
    from core.sfm.inputs import find_photos
    from core.sfm.pipeline import features_and_matches
    from core.sfm.report import Report

    root, poses = herz_photos
    work = tmp_path_factory.mktemp("herz_db")
    cfg = SfmConfig(images=root, out=work / "unused", threads=2)
    features_and_matches(work / "database.db", work, find_photos(root), {}, cfg, Report())
    return MappedScene(root, work / "database.db", poses, _truth(poses))


@pytest.fixture(scope="session", autouse=True)
def _quiet_colmap():
    """COLMAP's INFO log (every mapper step) would bury pytest's output."""
    import pycolmap

    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2
    yield
    pycolmap.logging.minloglevel = level
