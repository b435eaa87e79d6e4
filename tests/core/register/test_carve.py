"""Merging two registered fields: carving by the other capture's free space, ownership by
visibility, cameras moved between frames."""

import numpy as np
from scipy.spatial import cKDTree

from core.cameras import Camera, intrinsics
from core.gaussians import Gaussians, rotation_from_quat
from core.register.carve import camera_in_target, carve_pair, votes, CarveConfig
from core.register.field import subset
from core.register.merge import merge
from core.register.rigid import make_transform
from tests.helpers.fields import surface_field
from tests.helpers.scenes import look_at


def side_cameras(sign: float, n: int = 6) -> list[Camera]:
    """Cameras on one side (x of ``sign``) of the object, 3 units away, looking at it."""
    cams = []
    for i in range(n):
        a = np.deg2rad(-50 + 100 * i / (n - 1))
        c = np.array([sign * 3 * np.cos(a), 3 * np.sin(a), 1.0])
        cams.append(Camera(64, 64, intrinsics(60, 60, 32, 32), look_at(c, np.zeros(3))))
    return cams


def haze(n: int, centre, seed: int) -> Gaussians:
    g = Gaussians.random(n, sh_degree=0, seed=seed, extent=0.15)
    g.means = (g.means + np.asarray(centre, np.float32)).astype(np.float32)
    g.log_scales[:] = np.log(0.03)
    g.opacity_logits[:] = 0.0
    return g


def test_haze_in_front_of_the_other_capture_is_carved_and_each_side_kept_once():
    surface = surface_field(5000)
    a_cams, b_cams = side_cameras(-1.0), side_cameras(1.0)
    fog = haze(200, [1.2, 0.0, 0.1], seed=1)  # A's haze, between B's cameras and the object
    a, b = merge([surface, fog]), surface_field(5000, seed=7)
    keep_a, keep_b = carve_pair(a, a_cams, b, b_cams)
    assert keep_a[len(surface):].mean() < 0.05, "the haze B saw through is gone"
    merged = merge([subset(a, keep_a), subset(b, keep_b)])
    # every part of the object is still there, from one field or the other
    assert np.percentile(cKDTree(merged.means).query(surface.means)[0], 99) < 0.03
    # the faces towards A come from A, the faces towards B from B (one copy where one saw better)
    front_a = surface.means[:, 0] < -0.45
    assert keep_a[:len(surface)][front_a].mean() > 0.8
    assert keep_b[b.means[:, 0] < -0.45].mean() < 0.3
    assert keep_b[b.means[:, 0] > 0.45].mean() > 0.8


def test_votes_count_surface_and_free_space():
    g = surface_field(3000)
    cams = side_cameras(1.0, n=4)
    front = Gaussians(np.array([[1.0, 0.0, 0.1]], np.float32), np.array([[1, 0, 0, 0]], np.float32),
                      np.full((1, 3), np.log(0.02), np.float32), np.array([2.0], np.float32),
                      np.zeros((1, 1, 3), np.float32))
    behind = Gaussians(np.array([[-0.3, 0.0, 0.0]], np.float32), *[getattr(front, k) for k in
                       ("quats", "log_scales", "opacity_logits", "sh")])
    v = votes(merge([front, behind]), g, cams, CarveConfig())
    assert v.seen[0] == 4 and v.empty[0] == 4 and v.visible[0] == 2  # in front of g: free space;
    # unoccluded where g's surface is behind it (the views that see g's background there do not count)
    assert v.empty[1] == 0 and v.visible[1] == 0  # inside the box: hidden, nothing known against it


def test_camera_in_target_sees_the_moved_point_where_the_source_camera_saw_it():
    rng = np.random.default_rng(0)
    cam = Camera(64, 48, intrinsics(50, 50, 32, 24), look_at(np.array([3.0, 1, 1]), np.zeros(3)))
    T = make_transform(rotation_from_quat(rng.normal(size=4)), rng.normal(size=3), 1.8)
    p = rng.normal(size=(20, 3)) * 0.3
    moved = camera_in_target(cam, T)
    R = moved.cam_from_world[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    q = p @ T[:3, :3].T + T[:3, 3]
    project = lambda c, x: (lambda y: y[:, :2] / y[:, 2:])((x @ c.cam_from_world[:3, :3].T  # noqa: E731
                                                             + c.cam_from_world[:3, 3]) @ c.K.T)
    np.testing.assert_allclose(project(moved, q), project(cam, p), atol=1e-9)
