"""The viewport preview drawn offscreen (Mesa llvmpipe here) against core's rasterizer at the
same camera; view-dependent colour (SH 3) changes as core's does; edits rebuild it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import bpy
from core.cameras import intrinsics
from core.gaussians import Gaussians
from core.io.ply import write_ply
from core.preview import CV_FROM_GL, projection_from_intrinsics
from core.splat.render import rasterize
from tests.addon.helpers import object_names, remove_objects
from tests.helpers.fields import surface_field
from tests.helpers.scenes import look_at

W, H = 96, 72


@pytest.fixture(scope="module")
def gpu_ready():
    """Initialise Blender's GPU context headless (a tiny Workbench render does), or skip."""
    import gpu

    scene = bpy.context.scene
    engine, size = scene.render.engine, (scene.render.resolution_x, scene.render.resolution_y)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = 8
    try:
        bpy.ops.render.render()
        gpu.platform.backend_type_get()
    except (RuntimeError, SystemError) as e:
        pytest.skip(f"no GPU context headless: {e}")
    finally:
        scene.render.engine = engine
        scene.render.resolution_x, scene.render.resolution_y = size


@pytest.fixture
def preview(tessera, gpu_ready):
    import importlib

    return importlib.import_module(f"{tessera.__name__}.addon.preview")


def import_field(g: Gaussians, tmp_path):
    write_ply(tmp_path / "field.ply", g)
    before = object_names()
    assert bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "field.ply")) == {"FINISHED"}
    (name,) = object_names() - before
    return bpy.data.objects[name]


def camera(eye):
    K = intrinsics(80.0, 80.0, W / 2, H / 2)
    return K, look_at(np.asarray(eye, float), np.zeros(3))


def core_render(g: Gaussians, K, cam_from_world, degree: int) -> np.ndarray:
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float32))  # noqa: E731
    out = rasterize(t(g.means), t(g.quats), t(g.log_scales), t(g.opacity_logits), t(g.sh), t(K),
                    t(cam_from_world), W, H, sh_degree=degree)
    return torch.cat([out.rgb, out.alpha[..., None]], -1).numpy()


def gpu_render(preview, obj, K, cam_from_world) -> np.ndarray:
    view = CV_FROM_GL @ cam_from_world  # OpenGL view (y up, z back) from OpenCV
    return preview.draw_offscreen(obj, view, projection_from_intrinsics(K, W, H), W, H)


def psnr(a, b) -> float:
    return float(-10 * np.log10(np.mean((np.clip(a, 0, 1) - np.clip(b, 0, 1)) ** 2) + 1e-12))


def test_offscreen_draw_matches_the_rasterizer(preview, tmp_path):
    g = surface_field(3000, floaters=50)
    obj = import_field(g, tmp_path)
    try:
        assert obj.tessera_preview.enabled
        for eye in [(2.0, -1.5, 1.2), (-1.0, 2.2, -0.6)]:
            K, V = camera(eye)
            ours, ref = gpu_render(preview, obj, K, V), core_render(g, K, V, 0)
            assert ref[..., 3].mean() > 0.05  # the field is in view
            print(f"eye {eye}: PSNR rgb {psnr(ours[..., :3], ref[..., :3]):.1f} dB, "
                  f"alpha {psnr(ours[..., 3], ref[..., 3]):.1f} dB")
            assert psnr(ours[..., :3], ref[..., :3]) >= 30, psnr(ours[..., :3], ref[..., :3])
            assert psnr(ours[..., 3], ref[..., 3]) >= 30
    finally:
        remove_objects([obj.name])


def test_object_transform_moves_the_preview(preview, tmp_path):
    g = surface_field(2000)
    obj = import_field(g, tmp_path)
    try:
        from mathutils import Euler, Matrix, Vector

        obj.matrix_world = Matrix.LocRotScale(Vector((0.2, -0.1, 0.3)), Euler((0.3, 0.2, -0.5)).to_quaternion(),
                                              Vector((1.3,) * 3))
        bpy.context.view_layer.update()
        K, V = camera((2.5, -1.5, 1.5))
        moved = g.transformed(np.array(obj.matrix_world))
        assert psnr(gpu_render(preview, obj, K, V)[..., :3], core_render(moved, K, V, 0)[..., :3]) >= 30
    finally:
        remove_objects([obj.name])


def test_sh3_view_change_follows_the_rasterizer(preview, tmp_path):
    g = surface_field(2500)
    rng = np.random.default_rng(3)
    g.sh = np.concatenate([g.sh, rng.normal(0, 0.25, (len(g), 15, 3)).astype(np.float32)], axis=1)
    obj = import_field(g, tmp_path)
    try:
        obj.tessera_preview.sh_degree = 3
        K, V0 = camera((2.0, -1.5, 1.2))
        _, V1 = camera((2.1, -1.2, 1.4))  # a small move: mostly the view-dependent colour changes
        ours = [gpu_render(preview, obj, K, V)[..., :3] for V in (V0, V1)]
        ref = [core_render(g, K, V, 3)[..., :3] for V in (V0, V1)]
        for a, b in zip(ours, ref):
            assert psnr(a, b) >= 30
        d_ours, d_ref = ours[1] - ours[0], ref[1] - ref[0]
        big = np.abs(d_ref) > 0.05
        assert big.sum() > 100
        assert (np.sign(d_ours[big]) == np.sign(d_ref[big])).mean() > 0.95
        diff_psnr = psnr(0.5 + d_ours, 0.5 + d_ref)
        print(f"PSNR of the difference images: {diff_psnr:.1f} dB")
        assert diff_psnr >= 30
        obj.tessera_preview.sh_degree = 0  # and the preview can drop the view dependence
        flat = gpu_render(preview, obj, K, V0)[..., :3]
        assert psnr(flat, core_render(g, K, V0, 0)[..., :3]) >= 30
    finally:
        remove_objects([obj.name])


def test_edit_rebuilds_the_buffers(preview, tmp_path):
    g = surface_field(1500)
    obj = import_field(g, tmp_path)
    try:
        K, V = camera((2.0, -1.5, 1.2))
        gpu_render(preview, obj, K, V)
        bpy.context.view_layer.objects.active = obj
        for o in bpy.context.view_layer.objects:
            o.select_set(o is obj)
        assert bpy.ops.tessera.select_gaussians(criterion="OPACITY", threshold=2.0) == {"FINISHED"}  # all
        assert bpy.ops.tessera.delete_gaussians() == {"FINISHED"}
        assert np.abs(gpu_render(preview, obj, K, V)).max() == 0  # nothing left to draw
    finally:
        remove_objects([obj.name])


def test_viewport_sorts_off_the_ui_thread_and_swaps_in(preview, tmp_path):
    """``wait=False`` (the viewport): a moved view keeps drawing the last order while the sort
    runs on the worker; once done, the next draw takes it — the same order a waited sort gives."""
    import time as _time

    obj = import_field(surface_field(4000), tmp_path)
    try:
        splats = preview.gpu_splats(obj)
        K, V0 = camera((2.0, -1.5, 1.2))
        _, V1 = camera((-1.5, 2.0, 0.5))
        view = lambda V: CV_FROM_GL @ V  # noqa: E731
        assert splats.update_view(view(V0), 0, wait=False)  # the first frame: at once
        assert not splats.update_view(view(V1), 0, wait=False)  # moved: still the old order
        np.testing.assert_array_equal(splats.sorted_for, view(V0))
        t0 = _time.monotonic()
        while not splats.update_view(view(V1), 0, wait=False):
            assert _time.monotonic() - t0 < 30
            _time.sleep(0.01)
        np.testing.assert_array_equal(splats.sorted_for, view(V1))
        async_img = gpu_render(preview, obj, K, V1)
        preview.forget(obj)
        assert psnr(gpu_render(preview, obj, K, V1), async_img) > 80  # = the waited sort
    finally:
        remove_objects([obj.name])
