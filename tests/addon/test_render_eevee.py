"""Imported Gaussians rendered by EEVEE (Mesa llvmpipe here: the first render compiles its
shaders for about a minute and a half) cover the pixels core's rasterizer covers, as the
Cycles test checks; the splat material renders dithered (stochastic) transparency."""

from __future__ import annotations

import pytest

import bpy
from tests.addon.test_render_gaussians import H, IOU_MIN, W, iou, render_splats

IOU_EEVEE = 0.8  # #16's target


def eevee(scene) -> None:
    engines = {e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    scene.render.engine = "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in engines else "BLENDER_EEVEE"
    scene.eevee.taa_render_samples = 32


@pytest.mark.slow
def test_eevee_matches_core_rasterizer(tessera, tmp_path):
    g, cam, rgba, ref = render_splats(tmp_path, eevee)
    ours, theirs = rgba[..., 3] > 0.5, ref.alpha.numpy() > 0.5
    print(f"EEVEE IoU {iou(ours, theirs):.3f}")
    assert theirs.sum() > 0.1 * W * H
    assert iou(ours, theirs) >= IOU_EEVEE, f"IoU {iou(ours, theirs):.3f}"
    assert iou(ours, theirs[::-1]) < 0.5 * IOU_MIN  # a flipped image does not match
