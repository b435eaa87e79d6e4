"""``python -m core demo``: the whole pipeline on an embedded default scene.

1. Photos: datagen renders a small procedural town from the air (40 photos, 256×192,
   nadir and oblique, noisy GPS in their EXIF tags) with headless Blender, in a subprocess
   (core itself never imports bpy).
2. Cameras: structure from motion, ``adaptive`` (AdaSfM) with the EXIF GPS as priors; the
   recovered cameras are compared with the renderer's true ones (plotted in the report).
3. Gaussians: trained from the recovered cameras and sparse points, every 8th view held out.
4. Report: held-out PSNR/SSIM, renders beside the photos, the training curve and the camera
   plot, in ``OUT/report.md`` with its pictures.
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

CAPTURE = dict(layout="aerial", images=40, resolution=256, blocks=2, samples=16, seed=0, gps_sigma=3.0)
STEPS = 1500


def render_photos(out: Path) -> Path:
    """The demo capture (a datagen scene folder: images/ with EXIF GPS, true cameras)."""
    cmd = [sys.executable, "-m", "datagen", "scene", "--out", str(out)]
    for key, value in CAPTURE.items():
        cmd += [f"--{key.replace('_', '-')}", str(value)]
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(cmd, cwd=root)
    if r.returncode != 0 or not (out / "transforms.json").is_file():
        raise TesseraError("rendering the demo photos failed (see the messages above)", out)
    return out


def recover_cameras(capture: Path, out: Path) -> dict:
    """Structure from motion on the photos alone (+ EXIF GPS): the scene folder ``out``."""
    from .sfm.config import Method, Priors, SfmConfig
    from .sfm.pipeline import run_sfm, summary_line

    if (out / "report.json").is_file():  # resumable: the scene folder is written atomically
        return json.loads((out / "report.json").read_text())
    report = run_sfm(SfmConfig(images=capture / "images", out=out, method=Method.ADAPTIVE,
                               priors=Priors(exif=True), workers=2, cluster_size=16))
    print(summary_line(report, out))
    return report


def camera_errors(scene: Path, capture: Path) -> dict:
    """Recovered against true cameras after a similarity: errors and both sets of centres."""
    from .io.scene import read_scene
    from .io.transforms import read_transforms
    from .sfm.poses import centers, compare_poses

    est = {f.name: f.camera.cam_from_world for f in read_scene(scene).frames}
    truth = {f.name: f.camera.cam_from_world for f in read_transforms(capture / "transforms.json")}
    e = compare_poses(est, truth)
    names = e["names"]
    aligned = e["truth_from_est"].apply(centers(est, names))
    return dict(registered=e["registered"], photos=len(truth), rotation_deg=float(np.median(e["rotation_deg"])),
                center_m=float(np.median(e["center"])), names=names, aligned=aligned,
                true=centers(truth, names))


def camera_plot(errors: dict, path: Path) -> None:
    """Top view of the true camera centres and the recovered ones (after the similarity)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5))
    t, a = errors["true"], errors["aligned"]
    ax.scatter(t[:, 0], t[:, 1], s=40, facecolors="none", edgecolors="tab:blue", label="true")
    ax.scatter(a[:, 0], a[:, 1], s=8, color="tab:orange", label="recovered (SfM, aligned)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{errors['registered']}/{errors['photos']} cameras, median error "
                 f"{errors['center_m']:.2f} m, {errors['rotation_deg']:.2f}°")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, frameon=False)
    fig.tight_layout()
    with atomic_write(path) as f:
        fig.savefig(f, format="png", dpi=100)
    plt.close(fig)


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


def write_report(out: Path, report: dict, sfm: dict, errors: dict) -> Path:
    c = CAPTURE
    t = sfm["timings_s"]
    lines = [
        "# Tessera demo",
        "",
        f"Photos: a procedural town rendered by datagen from the air ({c['images']} photos, "
        f"{c['resolution']}×{c['resolution'] * 3 // 4}, GPS in EXIF with σ = {c['gps_sigma']} m), `capture/`.",
        f"Cameras: structure from motion (`adaptive`, EXIF GPS as priors) in {sfm['total_s']:.0f} s "
        f"(features {t.get('extraction', 0):.0f} s, matching {t.get('matching', 0):.0f} s): "
        f"**{errors['registered']}/{errors['photos']} registered, median rotation error "
        f"{errors['rotation_deg']:.3f}°, median centre error {errors['center_m']:.3f} m** against the "
        "renderer's true cameras (after a similarity), `scene/`.",
        "",
        "![cameras](cameras.png)",
        "",
        f"Gaussians: {report['gaussians']} after {STEPS} steps on the recovered cameras, `train/gaussians.ply`.",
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
    capture = render_photos(out / "capture")
    sfm = recover_cameras(capture, out / "scene")
    errors = camera_errors(out / "scene", capture)
    camera_plot(errors, out / "cameras.png")
    print(f"cameras: {errors['registered']}/{errors['photos']} registered, median rotation error "
          f"{errors['rotation_deg']:.3f} deg, centre error {errors['center_m']:.3f} m")
    cfg = TrainConfig(scene=out / "scene", out=out / "train", steps=STEPS, sh_degree=2,
                      checkpoint_every=500, resume=True,
                      densify=DensifyConfig(refine_start=300, refine_stop=1200, reset_every=10**9))
    train(cfg)
    report = evaluate_file(EvalConfig(scene=out / "scene", gaussians=out / "train" / "gaussians.ply"))
    contact_sheet(out / "train" / "eval" / "renders", out / "held_out.png")
    summary = dict(report, cameras={k: v for k, v in errors.items() if k not in ("names", "aligned", "true")})
    atomic_write_text(out / "report.json", json.dumps(summary, indent=2))
    path = write_report(out, report, sfm, errors)
    print(f"held-out PSNR {report['psnr']:.2f} dB, SSIM {report['ssim']:.4f}")
    print(f"report: {path}")
    return 0
