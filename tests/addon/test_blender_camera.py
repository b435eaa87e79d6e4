"""Blender's own projection of a camera object built from an OpenCV camera gives our pixels."""

import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

import bpy
from core.cameras import Camera, intrinsics
from tests.addon.helpers import blender_camera
from tests.helpers.scenes import look_at


@pytest.mark.parametrize("size,fy,shift", [((64, 48), 60.0, (5.0, -3.0)), ((48, 64), 60.0, (-4, 2)),
                                          ((80, 60), 66.0, (0, 0))])
def test_pixels_match_blender(size, fy, shift):
    rng = np.random.default_rng(1)
    w, h = size
    K = intrinsics(60.0, fy, w / 2 + shift[0], h / 2 + shift[1])
    cam = Camera(w, h, K, look_at(np.array([3.0, -2.0, 1.5]), np.zeros(3)))
    scene, obj = blender_camera(cam)
    pts = rng.normal(scale=0.4, size=(25, 3))
    ours, depth = cam.project(pts)
    theirs = []
    for p in pts:
        ndc = world_to_camera_view(scene, obj, Vector(p))
        theirs.append([ndc.x * w, (1 - ndc.y) * h, ndc.z])
    theirs = np.array(theirs)
    np.testing.assert_allclose(ours, theirs[:, :2], atol=1e-3)
    np.testing.assert_allclose(depth, theirs[:, 2], atol=1e-4)
    bpy.data.objects.remove(obj)
