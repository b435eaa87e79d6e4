"""Position priors from JSON files (plain and datagen's) and EXIF GPS."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from core.errors import TesseraError
from core.geo import GeoOrigin, local_from_latlonalt
from core.sfm.priors import read_priors


def test_plain_and_datagen_files(tmp_path):
    names = ["a/1.jpg", "2.jpg"]
    plain = tmp_path / "p.json"
    plain.write_text(json.dumps({"1.jpg": [1, 2, 3], "2.jpg": [4.5, 5, 6]}))
    got = read_priors(str(plain), tmp_path, names)
    assert set(got) == set(names) and np.allclose(got["a/1.jpg"], [1, 2, 3])
    datagen = tmp_path / "d.json"
    datagen.write_text(json.dumps({"frames": [{"file_path": "images/2.jpg", "position": [7, 8, 9]}]}))
    assert np.allclose(read_priors(str(datagen), tmp_path, names)["2.jpg"], [7, 8, 9])


def test_priors_of_skipped_photos_are_ignored(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"1.jpg": [1, 2, 3], "bad.jpg": [0, 0, 0]}))
    assert list(read_priors(str(path), tmp_path, ["1.jpg"], skipped=["bad.jpg"])) == ["1.jpg"]
    with pytest.raises(TesseraError, match=r"1 unknown images \(bad.jpg\)"):
        read_priors(str(path), tmp_path, ["1.jpg"])
    with pytest.raises(TesseraError, match="does not exist"):
        read_priors(str(tmp_path / "none.json"), tmp_path, ["1.jpg"])


def _dms(value: float):
    d = int(value)
    m = int((value - d) * 60)
    s = ((value - d) * 60 - m) * 60
    return (float(d), float(m), round(s, 6))


def _gps_jpeg(path, lat, lon, alt):
    exif = Image.Exif()
    exif[0x8825] = {1: "N", 2: _dms(lat), 3: "E", 4: _dms(lon), 5: b"\x00", 6: float(alt)}
    Image.new("RGB", (32, 32)).save(path, exif=exif)


def test_exif_gps_to_local_enu(tmp_path):
    origin = np.array([47.3769, 8.5417, 408.0])
    # 100 m north, 50 m east, 10 m up (small-angle approximation is good to millimetres here)
    north = origin + [100 / 111_194.9, 0, 0]
    east = origin + [0, 50 / (111_194.9 * np.cos(np.deg2rad(origin[0]))), 10]
    for name, lla in [("0.jpg", origin), ("1.jpg", north), ("2.jpg", east)]:
        _gps_jpeg(tmp_path / name, *lla)
    Image.new("RGB", (32, 32)).save(tmp_path / "nogps.jpg")
    got = read_priors("exif", tmp_path, ["0.jpg", "1.jpg", "2.jpg", "nogps.jpg"])
    assert set(got) == {"0.jpg", "1.jpg", "2.jpg"}
    np.testing.assert_allclose(got["0.jpg"], 0, atol=1e-6)
    np.testing.assert_allclose(got["1.jpg"], [0, 100, 0], atol=0.6)
    np.testing.assert_allclose(got["2.jpg"], [50, 0, 10], atol=0.6)
    assert np.allclose(local_from_latlonalt(origin[None], GeoOrigin(*origin)), 0)
    with pytest.raises(TesseraError, match="no photo has EXIF GPS"):
        read_priors("exif", tmp_path, ["nogps.jpg"])


def _synthetic_model(seed: int = 0):
    import pycolmap

    options = pycolmap.SyntheticDatasetOptions(
        num_rigs=1, num_cameras_per_rig=1, num_frames_per_rig=16, num_points3D=400,
        camera_model_id=pycolmap.CameraModelId.SIMPLE_PINHOLE, camera_params=[1280.0, 512.0, 384.0])
    pycolmap.set_random_seed(seed)
    truth = pycolmap.synthesize_dataset(options)
    pycolmap.synthesize_noise(pycolmap.SyntheticNoiseOptions(point2D_stddev=0.5), truth)
    return truth


@pytest.mark.parametrize("outlier", [False, True])
def test_prior_bundle_adjustment_moves_model_onto_priors(outlier):
    """A model in an arbitrary similarity frame ends on the true centres (priors = truth +
    2 cm noise, one of them 5 m off when ``outlier``), reprojection error unchanged."""
    import pycolmap

    from core.sfm.prior_ba import prior_bundle_adjustment

    truth = _synthetic_model()
    centers = {im.name: im.projection_center() for im in truth.images.values()}
    rec = pycolmap.Reconstruction(truth)
    q = np.array([0.1, 0.3, -0.2, 0.9])
    rec.transform(pycolmap.Sim3d(2.5, pycolmap.Rotation3d(q / np.linalg.norm(q)), np.array([3.0, -1.0, 2.0])))
    rng = np.random.default_rng(0)
    priors = {n: c + rng.normal(0, 0.02, 3) for n, c in centers.items()}
    if outlier:
        priors[sorted(priors)[0]] = priors[sorted(priors)[0]] + np.array([5.0, 0.0, 0.0])
    before = np.median([np.linalg.norm(im.projection_center() - centers[im.name]) for im in rec.images.values()])
    stats = prior_bundle_adjustment(rec, priors, sigma=0.02)
    errors = [np.linalg.norm(im.projection_center() - centers[im.name]) for im in rec.images.values()]
    assert stats["applied"] and stats["images_with_priors"] == 16 and before > 1.0
    assert np.median(errors) < 0.01 and np.max(errors) < 0.02  # the wrong prior does not pull
    assert rec.compute_mean_reprojection_error() < 1.0


def test_prior_bundle_adjustment_needs_three_priors():
    from core.sfm.prior_ba import prior_bundle_adjustment

    rec = _synthetic_model()
    name = next(iter(rec.images.values())).name
    assert prior_bundle_adjustment(rec, {name: np.zeros(3)}, 1.0) == {"images_with_priors": 1, "applied": False}


def test_priors_option_is_parsed_into_its_kind(tmp_path):
    """``--priors``: '' → none, 'exif' → the photos' GPS, anything else → a file (a file named
    exif is ./exif); the text round-trips through the saved config."""
    import argparse

    from core.config import add_dataclass_arguments, dataclass_from_args, to_jsonable
    from core.sfm.config import Priors, SfmConfig

    parser = argparse.ArgumentParser()
    add_dataclass_arguments(parser, SfmConfig)

    def parsed(*extra):
        return dataclass_from_args(SfmConfig, parser.parse_args(["--images", "a", "--out", "b", *extra])).priors

    assert not parsed() and parsed() == Priors()
    assert parsed("--priors", "exif") == Priors(exif=True) and parsed("--priors", "exif").file is None
    assert parsed("--priors", str(tmp_path / "p.json")) == Priors(file=tmp_path / "p.json")
    named_exif = parsed("--priors", "./exif")
    assert named_exif.file == Path("exif") and not named_exif.exif and str(named_exif) == "./exif"
    for text in ["", "exif", "./exif", str(tmp_path / "p.json")]:
        cfg = SfmConfig(images=Path("a"), out=Path("b"), priors=text)  # callers may pass the text
        assert Priors.parse(to_jsonable(cfg)["priors"]) == cfg.priors == Priors.parse(text)
    with pytest.raises(ValueError, match="not both"):
        Priors(exif=True, file=tmp_path)
