"""The viewport preview (headless bpy, offscreen; Mesa llvmpipe on a machine without a GPU).

    .venv/bin/python -m benchmarks.preview [--ply out/demo/gaussians.ply --scene out/demo/scene]
                                           [--n 1000000] [--width 1920 --height 1080]

1. Fidelity: a trained PLY drawn offscreen at each held-out camera of its scene, against
   core's rasterizer at the same camera (PSNR of RGB over black, and of alpha).
2. Scale: ``n`` random splats (SH 0) imported with the preview on; the seconds of the import,
   of the first draw (buffers built: splat texture, colours, depth order), of a redraw from
   the same view (draw only), of a redraw from a moved view (re-sort + draw), at
   ``width × height``; and the numpy cost of SH-3 view colours for ``n`` splats.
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
    rgb, alpha = [], []
    for f in held:
        c = f.camera
        ref = rasterize(t(g.means), t(g.quats), t(g.log_scales), t(g.opacity_logits), t(g.sh), t(c.K),
                        t(c.cam_from_world), c.width, c.height)
        ours = preview.draw_offscreen(obj, CV_FROM_GL @ c.cam_from_world,
                                      projection_from_intrinsics(c.K, c.width, c.height), c.width, c.height)
        rgb.append(psnr(ours[..., :3], ref.rgb.numpy()))
        alpha.append(psnr(ours[..., 3], ref.alpha.numpy()))
    print(f"fidelity: {ply} ({len(g)} splats, SH {g.sh_degree}; preview at SH 0), {len(held)} held-out views "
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
        preview.forget(obj)
        t_first = timed(lambda: preview.draw_offscreen(obj, views[0], P, width, height))
        t_same = min(timed(lambda: preview.draw_offscreen(obj, views[0], P, width, height)) for _ in range(3))
        t_moved = timed(lambda: preview.draw_offscreen(obj, views[1], P, width, height))
    g3 = Gaussians.random(n, sh_degree=3, seed=1)
    t_sh3 = timed(lambda: view_colors(g3, np.array([2.5, -2.0, 1.5]), 3))
    print(f"scale: {n} splats SH 0, {width}x{height} offscreen")
    print(f"  import (preview on)   {t_import:6.2f} s")
    print(f"  buffers               {t_build:6.2f} s  (splat texture, colours, depth order, index buffer)")
    print(f"  import + buffers      {t_import + t_build:6.2f} s  (target <= 2 s at 1M: what precedes the first frame)")
    print(f"  first draw            {t_first:6.2f} s  (buffers built, sorted, drawn, read back)")
    print(f"  redraw, same view     {t_same:6.3f} s  (draw + read back)")
    print(f"  redraw, moved view    {t_moved:6.3f} s  (re-sort + index buffer + draw + read back)")
    print(f"  SH 3 view colours     {t_sh3:6.3f} s  (numpy, on a view change with SH 3 on)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ply", type=Path, default=Path("out/demo/gaussians.ply"))
    ap.add_argument("--scene", type=Path, default=Path("out/demo/scene"))
    ap.add_argument("--n", type=int, default=1_000_000)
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
    scale(preview, args.n, args.width, args.height)


if __name__ == "__main__":
    main()
