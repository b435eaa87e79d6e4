"""Camera conventions: OpenCV internal, OpenGL/Blender camera axes, Z-up worlds, Blender lens."""

import cv2
import numpy as np
import pytest

from core.cameras import (
    BlenderLens,
    Camera,
    blender_lens_from_intrinsics,
    cam_from_world_from_opengl,
    change_world,
    intrinsics,
    intrinsics_from_blender_lens,
    opengl_from_cam_from_world,
    zup_from_yup,
)
from core.errors import TesseraError
from tests.helpers.scenes import ring_cameras


def project_opengl(K, world_from_cam_gl, points):
    """Independent reference: a camera looking down -z with y up (NeRF/Blender axes)."""
    p = (points - world_from_cam_gl[:3, 3]) @ world_from_cam_gl[:3, :3]  # camera coords
    depth = -p[:, 2]
    u = K[0, 2] + K[0, 0] * p[:, 0] / depth
    v = K[1, 2] - K[1, 1] * p[:, 1] / depth  # image rows grow downwards, y grows up
    return np.stack([u, v], 1), depth


def test_opengl_roundtrip_and_projection(rng):
    for cam in ring_cameras(5):
        gl = opengl_from_cam_from_world(cam.cam_from_world)
        np.testing.assert_allclose(cam_from_world_from_opengl(gl), cam.cam_from_world, atol=1e-12)
        pts = rng.normal(scale=0.5, size=(50, 3))
        uv, z = cam.project(pts)
        uv_ref, z_ref = project_opengl(cam.K, gl, pts)
        np.testing.assert_allclose(uv, uv_ref, atol=1e-9)
        np.testing.assert_allclose(z, z_ref, atol=1e-12)
        assert (z > 0).all()  # the points in front of the camera


def test_zup_from_yup_moves_up_axis_and_keeps_pixels(rng):
    T = zup_from_yup()
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], [0, 0, 1], atol=1e-15)  # Y-up → Z-up
    np.testing.assert_allclose(np.linalg.det(T[:3, :3]), 1.0)
    cam = ring_cameras(1)[0]
    pts = rng.normal(scale=0.5, size=(20, 3))
    pts_new = pts @ T[:3, :3].T + T[:3, 3]
    moved = Camera(cam.width, cam.height, cam.K, change_world(cam.cam_from_world, T))
    np.testing.assert_allclose(moved.project(pts_new)[0], cam.project(pts)[0], atol=1e-9)


def test_distortion_matches_opencv(rng):
    for cam in ring_cameras(3, distorted=True):
        pts = rng.normal(scale=0.5, size=(30, 3))
        uv, _ = cam.project(pts)
        R, t = cam.cam_from_world[:3, :3], cam.cam_from_world[:3, 3]
        ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, cam.K, cam.dist)
        np.testing.assert_allclose(uv, ref[:, 0], atol=1e-6)


@pytest.mark.parametrize("size", [(640, 480), (480, 640), (300, 300)])
@pytest.mark.parametrize("fy_ratio", [1.0, 1.1, 0.9])
def test_blender_lens_roundtrip(size, fy_ratio):
    w, h = size
    K = intrinsics(500.0, 500.0 * fy_ratio, w / 2 + 13.5, h / 2 - 7.25)
    lens = blender_lens_from_intrinsics(K, w, h)
    assert min(lens.pixel_aspect_x, lens.pixel_aspect_y) == 1.0
    assert lens.sensor_fit == ("HORIZONTAL" if w >= h else "VERTICAL")
    np.testing.assert_allclose(intrinsics_from_blender_lens(lens, w, h), K, atol=1e-9)


def test_blender_lens_known_values():
    # A 50 mm lens on a 36 mm sensor, horizontal fit, 1000 px wide: fx = 50/36·1000.
    lens = BlenderLens(50.0, 36.0, 24.0, "HORIZONTAL", shift_x=0.1, shift_y=-0.05)
    K = intrinsics_from_blender_lens(lens, 1000, 500)
    np.testing.assert_allclose(K[0, 0], 50 / 36 * 1000)
    np.testing.assert_allclose(K[:2, 2], [500 - 100, 250 - 50])
    auto = BlenderLens(50.0, 36.0, 24.0, "AUTO", 0.0, 0.0)
    np.testing.assert_allclose(intrinsics_from_blender_lens(auto, 500, 1000)[1, 1], 50 / 36 * 1000)


def test_camera_rejects_bad_values():
    with pytest.raises(ValueError, match="expected"):
        Camera(10, 10, np.eye(2), np.eye(4))
    with pytest.raises(TesseraError, match="non-finite"):
        Camera(10, 10, np.eye(3), np.full((4, 4), np.nan))
    with pytest.raises(TesseraError, match="image size"):
        Camera(0, 10, np.eye(3), np.eye(4))


def test_scaled_camera_keeps_pixel_geometry(rng):
    cam = ring_cameras(1, width=64, height=48)[0]
    half = cam.scaled(0.5)
    pts = rng.normal(scale=0.3, size=(10, 3))
    np.testing.assert_allclose(half.project(pts)[0], cam.project(pts)[0] * 0.5, atol=1e-9)
