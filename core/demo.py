"""``python -m core demo``: the pipeline on an embedded default scene, as far as it exists.

1. Photos: datagen renders a small procedural object (32 views, 128×128) with headless
   Blender, in a subprocess (core itself never imports bpy).
2. Cameras: today the renderer's ground-truth cameras (structure from motion joins here
   when it lands: photos → cameras → Gaussians).
3. Gaussians: trained from the object's sparse surface points, every 8th view held out.
4. Report: held-out PSNR/SSIM, renders beside the photos, the training curve, in
   ``OUT/report.md`` with its pictures.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from .errors import TesseraError
from .io.atomic import atomic_write, atomic_write_text
from .splat.evaluate import EvalConfig, evaluate_file
from .splat.strategy import DensifyConfig
from .splat.trainer import TrainConfig, train

OBJECT = dict(category="mug", seed=3, views=32, resolution=128, samples=16)
STEPS = 1500


def render_photos(out: Path) -> Path:
    """The demo object's photos and cameras (a datagen object folder)."""
    cmd = [sys.executable, "-m", "datagen", "objects", "--out", str(out), "--count", "1",
           "--views", str(OBJECT["views"]), "--resolution", str(OBJECT["resolution"]),
           "--seed", str(OBJECT["seed"]), "--samples", str(OBJECT["samples"]),
           "--categories", OBJECT["category"]]
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(cmd, cwd=root)
    objects = sorted((out / "objects").glob("*"))
    if r.returncode != 0 or not objects:
        raise TesseraError("rendering the demo photos failed (see the messages above)", out)
    return objects[0]


def contact_sheet(renders_dir: Path, path: Path, columns: int = 2) -> None:
    """One picture of the held-out views: each row photo | render, ``columns`` pairs a row."""
    from PIL import Image

    tiles = [np.asarray(Image.open(p).convert("RGB")) for p in sorted(renders_dir.glob("*.png"))]
    if not tiles:
        return
    h, w, _ = tiles[0].shape
    rows = (len(tiles) + columns - 1) // columns
    sheet = np.full((rows * (h + 4), columns * (w + 4), 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, columns)
        sheet[r * (h + 4):r * (h + 4) + h, c * (w + 4):c * (w + 4) + w] = t
    with atomic_write(path) as f:
        Image.fromarray(sheet).save(f, format="PNG")


def write_report(out: Path, report: dict, scene: Path) -> Path:
    lines = [
        "# Tessera demo",
        "",
        f"Scene: procedural {OBJECT['category']} rendered by datagen ({OBJECT['views']} views, "
        f"{OBJECT['resolution']}×{OBJECT['resolution']}), `{scene}`.",
        "Cameras: the renderer's ground truth (structure from motion is not wired in yet).",
        f"Gaussians: {report['gaussians']} after {STEPS} steps, `train/gaussians.ply`.",
        "",
        f"**Held-out PSNR {report['psnr']:.2f} dB, SSIM {report['ssim']:.4f}** "
        f"on {len(report['views'])} views (every 8th).",
        "",
        "Held-out views, photo | render:",
        "",
        "![held-out views](held_out.png)",
        "",
        "![training curve](train/eval/training_curve.png)",
        "",
    ]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


def main(out: Path) -> int:
    out = Path(out)
    scene = render_photos(out / "photos")
    print(f"photos and cameras: {scene}")
    cfg = TrainConfig(scene=scene, out=out / "train", steps=STEPS, background="white", sh_degree=2,
                      checkpoint_every=500, resume=True,
                      densify=DensifyConfig(refine_start=300, refine_stop=1200, reset_every=10**9))
    train(cfg)
    report = evaluate_file(EvalConfig(scene=scene, gaussians=out / "train" / "gaussians.ply",
                                      background="white"))
    contact_sheet(out / "train" / "eval" / "renders", out / "held_out.png")
    atomic_write_text(out / "report.json", json.dumps(report, indent=2))
    path = write_report(out, report, scene)
    print(f"held-out PSNR {report['psnr']:.2f} dB, SSIM {report['ssim']:.4f}")
    print(f"report: {path}")
    print("not yet in the demo: photos → cameras by structure from motion (the cameras are the"
          " renderer's ground truth).")
    return 0
