"""Imported Gaussians rendered by Cycles cover the pixels core's rasterizer covers.

A PLY written by core is imported and rendered through a camera built with core's
OpenCV → Blender conversions; the alpha masks (alpha > 0.5) of Cycles and of
``core.splat.render.rasterize`` must overlap with IoU > 0.6. The two differ by design in
small ways: 3DGS linearises the projection (EWA) and dilates each 2D covariance by
0.3 px², Cycles filters over the pixel and samples (16 samples here), and the icosphere
cuts each Gaussian at 3σ. Measured IoU is ~0.88; a wrong world frame or a flipped image (the
negative controls below) gives 0.15-0.25.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import bpy
from core.cameras import Camera, intrinsics
from core.gaussians import Gaussians
from core.io.ply import write_ply
from core.splat.render import rasterize
from tests.addon.helpers import blender_camera, object_names, remove_objects
from tests.helpers.scenes import look_at

W, H = 48, 40
IOU_MIN = 0.6
COLOUR_MAX = 0.06  # mean |Δ| of display RGB where both masks are set (measured ~0.02)


def splats() -> Gaussians:
    g = Gaussians.random(40, sh_degree=0, seed=3, extent=0.9)
    rng = np.random.default_rng(3)
    g.log_scales = rng.uniform(-3.0, -2.3, (len(g), 3)).astype(np.float32)
    g.opacity_logits = rng.uniform(0.5, 3.0, len(g)).astype(np.float32)
    return g


def core_render(g: Gaussians, cam: Camera):
    t = [torch.tensor(a) for a in (g.means, g.quats, g.log_scales, g.opacity_logits, g.sh)]
    return rasterize(*t, torch.tensor(cam.K, dtype=torch.float32),
                     torch.tensor(cam.cam_from_world, dtype=torch.float32), cam.width, cam.height)


def core_alpha(g: Gaussians, cam: Camera) -> np.ndarray:
    return core_render(g, cam).alpha.numpy()


def render_exr(path, keep, configure) -> np.ndarray:
    """Premultiplied linear RGBA [H, W, 4] of a render (engine set by ``configure(scene)``)
    showing only the objects in ``keep``, transparent film, read back from OpenEXR."""
    scene = bpy.context.scene
    hidden = [o for o in scene.objects if o.name not in keep and not o.hide_render]
    for o in hidden:  # the startup file's cube and light
        o.hide_render = True
    configure(scene)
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
    return px[::-1]  # [H, W, 4]; Blender's rows go bottom-up


def cycles(scene) -> None:
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device, c.samples, c.use_denoising, c.use_adaptive_sampling = "CPU", 16, False, False
    c.transparent_max_bounces, c.max_bounces, c.filter_width = 256, 256, 0.01
    c.seed = 0


def render_splats(tmp_path, configure):
    """(Gaussians, test camera, render RGBA, core's render) of ``splats()`` imported and
    rendered through a camera built with core's OpenCV → Blender conversion."""
    g = splats()
    write_ply(tmp_path / "g.ply", g)
    cam = Camera(W, H, intrinsics(50.0, 50.0, W / 2 + 1.5, H / 2 - 1.0),
                 look_at(np.array([2.0, -1.2, 1.0]), np.zeros(3)))
    before = object_names()
    assert bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "g.ply")) == {"FINISHED"}
    scene, cam_obj = blender_camera(cam)
    scene.camera = cam_obj
    try:
        rgba = render_exr(tmp_path / "render.exr", object_names() - before, configure)
    finally:
        remove_objects(object_names() - before)
    return g, cam, rgba, core_render(g, cam)


def unpremultiplied_srgb(rgba: np.ndarray) -> np.ndarray:
    """[H, W, 3] display colour of a premultiplied scene-linear RGBA render."""
    lin = np.clip(rgba[..., :3] / np.maximum(rgba[..., 3:], 1e-6), 0, None)
    return np.where(lin <= 0.0031308, lin * 12.92, 1.055 * lin ** (1 / 2.4) - 0.055)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.mark.slow
def test_cycles_matches_core_rasterizer(tessera, tmp_path):
    g, cam, rgba, ref = render_splats(tmp_path, cycles)
    ours, theirs = rgba[..., 3] > 0.5, ref.alpha.numpy() > 0.5
    assert theirs.sum() > 0.1 * W * H, "the test scene should cover a good part of the image"
    assert iou(ours, theirs) > IOU_MIN, f"IoU {iou(ours, theirs):.3f}"
    # Colour: 3DGS blends display (sRGB) values, Cycles linear ones; close, not equal.
    both = ours & theirs
    ref_rgb = ref.rgb.numpy() / np.maximum(ref.alpha.numpy()[..., None], 1e-6)
    err = np.abs(unpremultiplied_srgb(rgba)[both] - ref_rgb[both]).mean()
    assert err < COLOUR_MAX, f"mean colour error {err:.3f}"
    # Negative controls: the splats taken as Y-up, or the image flipped, do not match.
    yup = Gaussians(g.means[:, [0, 2, 1]] * [1, -1, 1], g.quats, g.log_scales, g.opacity_logits, g.sh)
    assert iou(ours, core_alpha(yup, cam) > 0.5) < 0.5 * IOU_MIN
    assert iou(ours, theirs[::-1]) < 0.5 * IOU_MIN
    assert iou(ours, theirs[:, ::-1]) < 0.5 * IOU_MIN
