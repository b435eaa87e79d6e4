"""Importing a million splats into Blender (headless bpy), seconds.

    .venv/bin/python -m benchmarks.import_splats [--n 1000000] [--sh-degree 0]   (from the checkout's root)

Writes ``n`` random Gaussians with core's PLY writer (not timed), loads the checkout as the
extension ``bl_ext.tessera_bench.tessera`` (as the add-on tests do), then prints the seconds of
- ``tessera.import_gaussians``: read the PLY and build the object (target ≤ 10 s at 1M),
- one evaluation of its geometry-nodes modifier (instancing at the default density),
- ``tessera.export_gaussians`` back to a PLY.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPO = "tessera_bench"


def load_extension() -> str:
    import addon_utils
    import bpy

    d = tempfile.mkdtemp(prefix="tessera-bench-")  # holds one symlink
    os.symlink(ROOT, os.path.join(d, "tessera"))
    bpy.context.preferences.extensions.repos.new(name=REPO, module=REPO, custom_directory=d, source="USER")
    module = f"bl_ext.{REPO}.tessera"
    assert addon_utils.enable(module, default_set=True) is not None, f"{module} did not load"
    return module


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def instances(obj) -> int:
    """Instances the evaluated modifier made (the splats shown at the current density)."""
    import bpy

    geometry = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).evaluated_geometry()
    cloud = geometry.instances_pointcloud()
    return 0 if cloud is None else len(cloud.points)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="number of splats")
    ap.add_argument("--sh-degree", type=int, default=0, help="SH degree of the random splats")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="tessera-import-") as tmp:
        run(Path(tmp), args.n, args.sh_degree)


def run(tmp: Path, n: int, sh_degree: int) -> None:
    import bpy

    from core.gaussians import Gaussians
    from core.io.ply import write_ply

    ply = tmp / "splats.ply"
    write_ply(ply, Gaussians.random(n, sh_degree=sh_degree, seed=0))
    load_extension()
    t_import = timed(lambda: bpy.ops.tessera.import_gaussians(filepath=str(ply)))
    obj = bpy.context.active_object
    assert len(obj.data.vertices) == n
    obj.update_tag()  # evaluate the modifier again, on its own
    t_eval = timed(bpy.context.view_layer.update)
    shown = instances(obj)
    t_export = timed(lambda: bpy.ops.tessera.export_gaussians(filepath=str(tmp / "out.ply")))
    mb = ply.stat().st_size / 2**20
    print(f"{n} splats, SH degree {sh_degree}, PLY {mb:.0f} MB")
    print(f"import   {t_import:6.2f} s  (target <= 10 s at 1M)")
    print(f"display  {t_eval:6.2f} s  (a geometry-nodes evaluation, {shown} instances)")
    print(f"export   {t_export:6.2f} s")


if __name__ == "__main__":
    main()
