"""transforms.json flavours ↔ cameras, and the errors a user can cause."""

import json
import math

import numpy as np
import pytest

from core.cameras import opengl_from_cam_from_world
from core.errors import TesseraError
from core.io.transforms import Frame, read_transforms, write_transforms
from tests.helpers.scenes import ring_cameras, write_png


def nerf_synthetic(root, n=3, w=40, h=30, angle=0.7):
    for split in ("train", "test"):
        frames = []
        for i in range(n):
            write_png(root / split / f"r_{i}.png", w, h, seed=i)
            c2w = opengl_from_cam_from_world(ring_cameras(n, seed=1)[i].cam_from_world)
            frames.append({"file_path": f"./{split}/r_{i}", "transform_matrix": c2w.tolist()})
        (root / f"transforms_{split}.json").write_text(
            json.dumps({"camera_angle_x": angle, "frames": frames}))


def test_nerf_synthetic_flavour(tmp_path):
    nerf_synthetic(tmp_path)
    frames = read_transforms(tmp_path)
    assert [f.split for f in frames] == ["train"] * 3 + ["test"] * 3
    cam = frames[0].camera
    assert (cam.width, cam.height) == (40, 30)
    np.testing.assert_allclose(cam.fx, 20 / math.tan(0.35))
    assert cam.fy == cam.fx and (cam.cx, cam.cy) == (20, 15)
    expected = ring_cameras(3, seed=1)[1].cam_from_world
    np.testing.assert_allclose(frames[1].camera.cam_from_world, expected, atol=1e-12)
    assert frames[0].image_path.name == "r_0.png" and frames[0].image_path.is_absolute()


def test_instant_ngp_flavour_with_per_frame_intrinsics(tmp_path):
    cams = ring_cameras(3, width=32, height=24, distorted=True)
    meta = {"fl_x": 30.0, "fl_y": 31.0, "cx": 16.5, "cy": 12.5, "w": 32, "h": 24, "k1": 0.1,
            "frames": []}
    for i, c in enumerate(cams):
        write_png(tmp_path / "images" / f"{i}.png", 32, 24)
        meta["frames"].append({"file_path": f"images/{i}.png",
                               "transform_matrix": opengl_from_cam_from_world(c.cam_from_world).tolist()})
    meta["frames"][2].update({"fl_x": 40.0, "k2": -0.02})
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    frames = read_transforms(tmp_path / "transforms.json")
    assert frames[0].camera.fx == 30.0 and frames[0].camera.fy == 31.0
    assert frames[2].camera.fx == 40.0 and frames[2].camera.fy == 31.0
    np.testing.assert_array_equal(frames[2].camera.dist, [0.1, -0.02, 0, 0, 0])
    np.testing.assert_array_equal(frames[0].camera.dist, [0.1, 0, 0, 0, 0])


def test_write_read_roundtrip(tmp_path):
    cams = ring_cameras(4, distorted=True)
    frames = [Frame(write_png(tmp_path / "img" / f"{i}.png", c.width, c.height), c,
                    "test" if i == 3 else "train") for i, c in enumerate(cams)]
    write_transforms(tmp_path / "transforms.json", frames)
    back = read_transforms(tmp_path)
    for a, b in zip(frames, back):
        assert a.image_path == b.image_path and a.split == b.split
        np.testing.assert_allclose(b.camera.K, a.camera.K)
        np.testing.assert_allclose(b.camera.dist, a.camera.dist)
        np.testing.assert_allclose(b.camera.cam_from_world, a.camera.cam_from_world, atol=1e-12)
    # identical intrinsics are written once, at the top
    same = [Frame(f.image_path, ring_cameras(4)[0]) for f in frames]
    write_transforms(tmp_path / "t2.json", same)
    meta = json.loads((tmp_path / "t2.json").read_text())
    assert "fl_x" in meta and "fl_x" not in meta["frames"][0]


def test_missing_image_names_frame(tmp_path):
    nerf_synthetic(tmp_path)
    (tmp_path / "test" / "r_2.png").unlink()
    with pytest.raises(TesseraError, match=r"transforms_test\.json: frame 2: image './test/r_2' not found"):
        read_transforms(tmp_path)


@pytest.mark.parametrize("meta,match", [
    ({"camera_angle_x": 0.5}, "no 'frames'"),
    ({"camera_angle_x": 0.5, "frames": []}, "no 'frames'"),
    ({"camera_angle_x": 0.5, "frames": [{"file_path": "a.png"}]}, "lacks"),
    ({"frames": [{"file_path": "a.png", "transform_matrix": np.eye(4).tolist()}]}, "no focal length"),
    ({"camera_angle_x": 0.5, "frames": [{"file_path": "a.png", "transform_matrix": [[1, 2]]}]}, "shape"),
    ({"camera_angle_x": 0.5,
      "frames": [{"file_path": "a.png", "transform_matrix": [[float("nan")] * 4] * 4}]}, "non-finite"),
    ({"camera_angle_x": 0.5, "camera_model": "OPENCV_FISHEYE",
      "frames": [{"file_path": "a.png", "transform_matrix": np.eye(4).tolist()}]}, "not supported"),
])
def test_bad_transforms(tmp_path, meta, match):
    write_png(tmp_path / "a.png", 8, 8)
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(TesseraError, match=match):
        read_transforms(tmp_path)


def test_invalid_json(tmp_path):
    (tmp_path / "transforms.json").write_text("{not json")
    with pytest.raises(TesseraError, match="invalid JSON"):
        read_transforms(tmp_path)


def test_lego_reference_data(shared_data):
    frames = read_transforms(shared_data / "lego")
    assert len(frames) == 100
    meta = json.loads((shared_data / "lego" / "transforms_train.json").read_text())
    cam = frames[0].camera
    assert (cam.width, cam.height) == (800, 800)
    np.testing.assert_allclose(cam.fx, 400 / math.tan(meta["camera_angle_x"] / 2))
    # lego cameras look at the object near the origin: the origin projects inside the image
    for f in frames[:10]:
        uv, z = f.camera.project(np.zeros((1, 3)))
        assert z[0] > 0 and (0 < uv[0]).all() and (uv[0] < 800).all()
