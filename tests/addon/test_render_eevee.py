"""Imported Gaussians rendered by EEVEE (Mesa llvmpipe here: the first render compiles its
shaders for about a minute and a half) cover the pixels core's rasterizer covers, as the
Cycles test checks; the splat material renders dithered (stochastic) transparency."""

from __future__ import annotations

import numpy as np
import pytest

import bpy
from core.cameras import Camera, intrinsics
from core.io.ply import write_ply
from tests.addon.helpers import blender_camera, object_names, remove_objects
from tests.addon.test_render_gaussians import H, IOU_MIN, W, core_render, iou, splats
from tests.helpers.scenes import look_at

IOU_EEVEE = 0.8  # #16's target


def eevee_render(path, keep) -> np.ndarray:
    scene = bpy.context.scene
    hidden = [o for o in scene.objects if o.name not in keep and not o.hide_render]
    for o in hidden:
        o.hide_render = True
    engines = {e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    scene.render.engine = "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in engines else "BLENDER_EEVEE"
    scene.eevee.taa_render_samples = 32
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.filepath = str(path)
    try:
        bpy.ops.render.render(write_still=True)
    finally:
        for o in hidden:
            o.hide_render = False
    img = bpy.data.images.load(str(path))
    px = np.array(img.pixels[:], dtype=np.float32).reshape(img.size[1], img.size[0], 4)
    bpy.data.images.remove(img)
    return px[::-1]


@pytest.mark.slow
def test_eevee_matches_core_rasterizer(tessera, tmp_path):
    g = splats()
    write_ply(tmp_path / "g.ply", g)
    cam = Camera(W, H, intrinsics(50.0, 50.0, W / 2 + 1.5, H / 2 - 1.0),
                 look_at(np.array([2.0, -1.2, 1.0]), np.zeros(3)))
    before = object_names()
    assert bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "g.ply")) == {"FINISHED"}
    scene, cam_obj = blender_camera(cam)
    scene.camera = cam_obj
    try:
        rgba = eevee_render(tmp_path / "eevee.exr", object_names() - before)
    finally:
        remove_objects(object_names() - before)
    ours, theirs = rgba[..., 3] > 0.5, core_render(g, cam).alpha.numpy() > 0.5
    print(f"EEVEE IoU {iou(ours, theirs):.3f}")
    assert theirs.sum() > 0.1 * W * H
    assert iou(ours, theirs) >= IOU_EEVEE, f"IoU {iou(ours, theirs):.3f}"
    assert iou(ours, theirs[::-1]) < 0.5 * IOU_MIN  # a flipped image does not match
