"""``python -m core eval``: held-out PSNR/SSIM of a trained PLY, renders beside the ground
truth, the training curve as a PNG, and the figures in a JSON report."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..config import field
from ..errors import TesseraError
from ..io.atomic import atomic_write, atomic_write_text
from ..io.outdir import claim_output
from ..io.ply import read_ply
from ..io.scene import read_scene
from .data import load_views, split_train_test
from .loss import psnr, ssim
from .model import params_from_gaussians, sh_of
from .render import rasterize
from .trainer import BACKGROUNDS


@dataclass
class EvalConfig:
    """Evaluating trained Gaussians on a scene's held-out views."""

    scene: Path = field(help="scene folder")
    gaussians: Path = field(help="3DGS PLY to evaluate")
    downscale: float = field(1.0, "divide image width and height by this")
    background: str = field("white", "background colour: white or black")
    test_every: int = field(8, "hold out every n-th view when the scene has no test split")
    out: Path | None = field(None, "report folder (default: beside the PLY, eval/)")


def save_png(path: Path, image: np.ndarray) -> None:
    from PIL import Image

    with atomic_write(path) as f:
        Image.fromarray((np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)).save(f, format="PNG")


def plot_curve(log: list[dict], path: Path) -> None:
    """Training loss and PSNR against step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in log]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(steps, [r["loss"] for r in log], lw=0.6)
    ax[0].set(xlabel="step", ylabel="loss", yscale="log", title="training loss")
    k = max(1, len(log) // 200)  # smooth the per-view PSNR over a moving window
    p = np.convolve([r["psnr"] for r in log], np.ones(k) / k, mode="valid")
    ax[1].plot(steps[k - 1:], p, lw=0.8)
    ax[1].set(xlabel="step", ylabel="PSNR (dB)", title="training PSNR")
    fig.tight_layout()
    with atomic_write(path) as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)


@torch.no_grad()
def evaluate_file(cfg: EvalConfig) -> dict:
    if cfg.background not in BACKGROUNDS:
        raise TesseraError(f"unknown background {cfg.background!r} (white or black)")
    scene = read_scene(cfg.scene, load_points=False)
    _, test_frames = split_train_test(scene, cfg.test_every)
    if not test_frames:
        raise TesseraError("no held-out views to evaluate", cfg.scene)
    bg = np.array(BACKGROUNDS[cfg.background], np.float32)
    views = load_views(scene, None, cfg.downscale, bg, test_frames)
    g = read_ply(cfg.gaussians)
    out_dir = Path(cfg.out) if cfg.out else Path(cfg.gaussians).parent / "eval"
    with claim_output(out_dir, "eval", [cfg.scene, cfg.gaussians]):
        return _evaluate(cfg, views, g, bg, out_dir)


def _evaluate(cfg: EvalConfig, views, g, bg, out_dir: Path) -> dict:
    p = params_from_gaussians(g, g.sh_degree)
    per_view = []
    for v in views:
        o = rasterize(p["means"], p["quats"], p["log_scales"], p["opacity_logits"], sh_of(p), v.K,
                      v.cam_from_world, v.camera.width, v.camera.height, background=torch.tensor(bg))
        per_view.append(dict(view=v.name, psnr=psnr(o.rgb, v.image), ssim=float(ssim(o.rgb, v.image))))
        save_png(out_dir / "renders" / f"{v.name}.png", np.concatenate([v.image.numpy(), o.rgb.numpy()], 1))
    report = dict(psnr=float(np.mean([r["psnr"] for r in per_view])),
                  ssim=float(np.mean([r["ssim"] for r in per_view])), views=per_view,
                  gaussians=len(g), scene=str(cfg.scene), downscale=cfg.downscale)
    log_path = Path(cfg.gaussians).parent / "log.json"
    if log_path.is_file():
        plot_curve(json.loads(log_path.read_text()), out_dir / "training_curve.png")
        report["training_curve"] = str(out_dir / "training_curve.png")
    atomic_write_text(out_dir / "report.json", json.dumps(report, indent=2))
    return report
