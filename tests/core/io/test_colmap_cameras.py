"""The numpy COLMAP cameras/images reader (for Blender) against pycolmap's reader."""

import struct

import numpy as np
import pycolmap
import pytest

from core.errors import TesseraError
from core.io.colmap import read_colmap, write_colmap
from core.io.colmap_cameras import read_colmap_frames
from tests.core.io.test_colmap import model


@pytest.mark.parametrize("text", [False, True])
@pytest.mark.parametrize("distorted", [False, True])
def test_frames_equal_pycolmaps(tmp_path, text, distorted):
    write_colmap(tmp_path / "sparse", model(tmp_path, distorted), tmp_path / "images", text=text)
    ours = read_colmap_frames(tmp_path / "sparse", tmp_path / "images")
    ref = read_colmap(tmp_path / "sparse", tmp_path / "images").frames
    assert [f.image_path for f in ours] == [f.image_path for f in ref]
    for a, b in zip(ours, ref):
        assert (a.camera.width, a.camera.height) == (b.camera.width, b.camera.height)
        np.testing.assert_allclose(a.camera.K, b.camera.K, atol=1e-12)
        np.testing.assert_allclose(a.camera.dist, b.camera.dist, atol=1e-12)
        np.testing.assert_allclose(a.camera.cam_from_world, b.camera.cam_from_world, atol=1e-12)


def test_images_with_2d_points_and_simple_radial(tmp_path):
    """A model with observations (the 2D-point lists the reader skips) and SIMPLE_RADIAL."""
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="SIMPLE_RADIAL", width=40, height=30,
                                                    params=[35.0, 20.0, 15.0, 0.01], camera_id=3))
    for i in range(3):
        im = pycolmap.Image(name=f"sub/{i}.png", keypoints=np.arange(2.0 * (i + 2)).reshape(-1, 2), camera_id=3,
                            image_id=i + 7)
        q = np.array([0.1 * i, 0.2, 0.3, 0.9])  # xyzw
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(q / np.linalg.norm(q)), np.array([i, -1.0, 2.0]))
        rec.add_image_with_trivial_frame(im, pose)
    (tmp_path / "m").mkdir()
    rec.write_binary(str(tmp_path / "m"))
    ours = read_colmap_frames(tmp_path / "m")
    ref = read_colmap(tmp_path / "m").frames
    assert [f.image_path.name for f in ours] == ["0.png", "1.png", "2.png"]
    assert all(len(rec.images[i].points2D) == i - 5 for i in rec.images)  # 2, 3, 4 observations skipped
    for a, b in zip(ours, ref):
        np.testing.assert_allclose(a.camera.K, b.camera.K)
        np.testing.assert_allclose(a.camera.dist, b.camera.dist)
        np.testing.assert_allclose(a.camera.cam_from_world, b.camera.cam_from_world, atol=1e-12)


def test_bad_models_name_the_file(tmp_path):
    with pytest.raises(TesseraError, match="not a COLMAP model"):
        read_colmap_frames(tmp_path)
    write_colmap(tmp_path / "s", model(tmp_path, False), tmp_path / "images")
    data = (tmp_path / "s" / "images.bin").read_bytes()
    (tmp_path / "s" / "images.bin").write_bytes(data[:-5])
    with pytest.raises(TesseraError, match="truncated or corrupt") as e:
        read_colmap_frames(tmp_path / "s")
    assert "images.bin" in str(e.value)
    write_colmap(tmp_path / "t", model(tmp_path, False), tmp_path / "images", text=True)
    (tmp_path / "t" / "cameras.txt").write_text("1 EQUIRECTANGULAR 10 10 1 2 3 4\n")
    with pytest.raises(TesseraError, match="not supported") as e:
        read_colmap_frames(tmp_path / "t")
    assert "cameras.txt" in str(e.value)
    (tmp_path / "t" / "cameras.txt").write_text("9 PINHOLE 10 10 1 1 5 5\n")
    with pytest.raises(TesseraError, match="names camera 1, which the model lacks"):
        read_colmap_frames(tmp_path / "t")
    (tmp_path / "u").mkdir()
    (tmp_path / "u" / "cameras.bin").write_bytes(struct.pack("<Q", 0))
    (tmp_path / "u" / "images.bin").write_bytes(struct.pack("<Q", 0))
    with pytest.raises(TesseraError, match="no images"):
        read_colmap_frames(tmp_path / "u")
