"""The viewport preview (headless bpy, offscreen; Mesa llvmpipe on a machine without a GPU).

    .venv/bin/python -m benchmarks.preview [--ply out/demo/train/gaussians.ply --scene out/demo/scene]
                                           [--n 1000000] [--width 1920 --height 1080]

1. Fidelity: a trained PLY drawn offscreen at each held-out camera of its scene, against
   core's rasterizer at the same camera (PSNR of RGB over black, and of alpha).
2. Scale: ``n`` random splats (SH 0) imported with the preview on; the seconds of the import,
   of building the buffers (splat texture, colours, depth order, index buffer), of one frame
   (buffers ready, draw and read back) at ``width × height``, of the re-sort when the view
   moves; and the numpy cost of SH-3 view colours for ``n`` splats.
   Target: ≤ 33 ms a frame at 1920×1080 for 1M splats on a GPU; import ≤ 2 s at SH 0.
"""

from __future__ import annotations

import argparse
import importlib
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.import_splats import load_extension


def init_gpu() -> None:
    """A tiny Workbench render creates Blender's GPU context headless."""
    import bpy

    s = bpy.context.scene
    s.render.engine, s.render.resolution_x, s.render.resolution_y = "BLENDER_WORKBENCH", 8, 8
    bpy.ops.render.render()


def import_ply(path: Path):
    import bpy

    assert bpy.ops.tessera.import_gaussians(filepath=str(path)) == {"FINISHED"}
    return bpy.context.active_object


def psnr(a, b) -> float:
    return float(-10 * np.log10(np.mean((np.clip(a, 0, 1) - np.clip(b, 0, 1)) ** 2) + 1e-12))


def fidelity(preview, ply: Path, scene: Path) -> None:
    import bpy
    import torch

    from core.io.ply import read_ply
    from core.io.scene import read_scene
    from core.preview import CV_FROM_GL, projection_from_intrinsics
    from core.splat.render import rasterize

    g = read_ply(ply)
    frames = read_scene(scene, load_points=False).frames
    held = [f for f in frames if f.split == "test"] or frames[::8]
    obj = import_ply(ply)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float32))  # noqa: E731
    for degree in sorted({0, g.sh_degree}):
        obj.tessera_preview.sh_degree = degree
        rgb, alpha = [], []
        for f in held:
            c = f.camera
            ref = rasterize(t(g.means), t(g.quats), t(g.log_scales), t(g.opacity_logits), t(g.sh), t(c.K),
                            t(c.cam_from_world), c.width, c.height, sh_degree=degree)
            ours = preview.draw_offscreen(obj, CV_FROM_GL @ c.cam_from_world,
                                          projection_from_intrinsics(c.K, c.width, c.height), c.width, c.height)
            rgb.append(psnr(ours[..., :3], ref.rgb.numpy()))
            alpha.append(psnr(ours[..., 3], ref.alpha.numpy()))
        print(f"fidelity: {ply} ({len(g)} splats), SH {degree} in both, {len(held)} held-out views "
              f"{held[0].camera.width}x{held[0].camera.height}: PSNR rgb mean {np.mean(rgb):.1f} dB "
              f"(min {np.min(rgb):.1f}), alpha mean {np.mean(alpha):.1f} dB (target >= 30)")
    bpy.data.objects.remove(obj)


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def scale(preview, n: int, width: int, height: int) -> None:
    from core.gaussians import Gaussians
    from core.io.ply import write_ply
    from core.preview import CV_FROM_GL, projection_from_intrinsics, view_colors
    from tests.helpers.scenes import look_at

    K = np.array([[width * 0.8, 0, width / 2], [0, width * 0.8, height / 2], [0, 0, 1]])
    P = projection_from_intrinsics(K, width, height)
    views = [CV_FROM_GL @ look_at(np.array(e), np.zeros(3)) for e in [(2.5, -2.0, 1.5), (2.4, -2.1, 1.6)]]
    with tempfile.TemporaryDirectory() as tmp:
        g = Gaussians.random(n, sh_degree=0, seed=0)
        g.log_scales -= 1.5  # ~1.5 % of the extent: a dense cloud, not one blur
        write_ply(Path(tmp) / "big.ply", g)
        holder = {}
        t_import = timed(lambda: holder.update(obj=import_ply(Path(tmp) / "big.ply")))
        obj = holder["obj"]
        vo = views[0] @ np.array(obj.matrix_world)
        t_build = timed(lambda: preview.gpu_splats(obj).update_view(vo, 0))
        t_draw = timed(lambda: preview.draw_offscreen(obj, views[0], P, width, height))  # buffers ready
        vo1 = views[1] @ np.array(obj.matrix_world)
        t_moved = timed(lambda: preview.gpu_splats(obj).update_view(vo1, 0))
    g3 = Gaussians.random(n, sh_degree=3, seed=1)
    t_sh3 = timed(lambda: view_colors(g3, np.array([2.5, -2.0, 1.5]), 3))
    print(f"scale: {n} splats SH 0, {width}x{height} offscreen")
    print(f"  import (preview on)   {t_import:6.2f} s")
    print(f"  buffers               {t_build:6.2f} s  (splat texture, colours, depth order, index buffer)")
    print(f"  import + buffers      {t_import + t_build:6.2f} s  (target <= 2 s at 1M: what precedes the first frame)")
    print(f"  draw + read back      {t_draw:6.2f} s  (one frame, buffers ready; GPU target <= 33 ms)")
    print(f"  view moved: re-sort   {t_moved:6.3f} s  (depth order + index buffer, CPU)")
    print(f"  SH 3 view colours     {t_sh3:6.3f} s  (numpy, on a view change with SH 3 on)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ply", type=Path, default=Path("out/demo/train/gaussians.ply"))
    ap.add_argument("--scene", type=Path, default=Path("out/demo/scene"))
    ap.add_argument("--n", type=int, default=1_000_000, help="splats of the scale test (0: skip it)")
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    args = ap.parse_args()
    import bpy  # noqa: F401  (makes the gpu module importable)
    import gpu

    module = load_extension()
    init_gpu()
    preview = importlib.import_module(f"{module}.addon.preview")
    print(f"GPU: {gpu.platform.renderer_get()} ({gpu.platform.backend_type_get()})")
    if args.ply.is_file() and args.scene.is_dir():
        fidelity(preview, args.ply, args.scene)
    else:
        print(f"fidelity: skipped ({args.ply} or {args.scene} missing: run `make demo` first)")
    if args.n > 0:
        scale(preview, args.n, args.width, args.height)


if __name__ == "__main__":
    main()
