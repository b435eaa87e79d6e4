"""COLMAP models ↔ cameras through pycolmap, checked against pycolmap's own projection."""

import numpy as np
import pycolmap
import pytest

from core.errors import TesseraError
from core.io.colmap import SparseModel, read_colmap, write_colmap
from core.io.transforms import Frame
from tests.helpers.scenes import ring_cameras


def model(tmp_path, distorted):
    cams = ring_cameras(4, distorted=distorted)
    if distorted:
        cams[0].dist[4] = 0.003  # k3: needs FULL_OPENCV
    frames = [Frame(tmp_path / "images" / f"{i:02d}.png", c) for i, c in enumerate(cams)]
    rng = np.random.default_rng(0)
    return SparseModel(frames, rng.normal(size=(30, 3)), rng.integers(0, 255, (30, 3), dtype=np.uint8))


@pytest.mark.parametrize("text", [False, True])
@pytest.mark.parametrize("distorted", [False, True])
def test_roundtrip(tmp_path, text, distorted):
    m = model(tmp_path, distorted)
    write_colmap(tmp_path / "sparse" / "0", m, tmp_path / "images", text=text)
    back = read_colmap(tmp_path / "sparse" / "0", tmp_path / "images")
    assert [f.image_path for f in back.frames] == [f.image_path.resolve() for f in m.frames]
    for a, b in zip(m.frames, back.frames):
        np.testing.assert_allclose(b.camera.K, a.camera.K)
        np.testing.assert_allclose(b.camera.dist, a.camera.dist)
        np.testing.assert_allclose(b.camera.cam_from_world, a.camera.cam_from_world, atol=1e-9)
    np.testing.assert_allclose(back.points, m.points)
    np.testing.assert_array_equal(back.colors, m.colors)


def test_pixels_agree_with_pycolmap(tmp_path):
    m = model(tmp_path, distorted=True)
    write_colmap(tmp_path / "sparse", m, tmp_path / "images")
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse"))
    for image_id, f in zip(sorted(rec.images), m.frames):
        im = rec.images[image_id]
        ours, _ = f.camera.project(m.points)
        theirs = np.array([im.project_point(p) for p in m.points])
        np.testing.assert_allclose(ours, theirs, atol=1e-6)


def test_not_a_model(tmp_path):
    with pytest.raises(TesseraError, match="not a COLMAP model"):
        read_colmap(tmp_path)
    (tmp_path / "cameras.txt").write_text("1 GARBAGE 10\n")
    with pytest.raises(TesseraError, match="cannot read COLMAP model"):
        read_colmap(tmp_path)
