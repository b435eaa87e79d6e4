"""``python -m core eval``: held-out PSNR/SSIM of a trained PLY, renders beside the ground
truth, the training curve as a PNG, and the figures in a JSON report."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..config import field, validate
from ..errors import TesseraError
from ..io.atomic import atomic_write, atomic_write_text
from ..io.outdir import claim_output
from ..io.ply import read_ply
from ..io.scene import read_scene
from .data import load_views, scene_extent, split_train_test
from .loss import psnr, ssim
from .model import params_from_gaussians, sh_of
from .render import rasterize
from .choices import Background
from .trainer import background_of


@dataclass
class EvalConfig:
    """Evaluating trained Gaussians on a scene's held-out views."""

    scene: Path = field(help="scene folder")
    gaussians: Path = field(help="3DGS PLY to evaluate")
    downscale: float = field(1.0, "divide image width and height by this", gt=0)
    background: Background = field(Background.WHITE, "background colour")
    test_every: int = field(8, "hold out every n-th view when the scene has no test split", ge=1)
    out: Path | None = field(None, "report folder (default: beside the PLY, eval/)")
    refine_test_poses: bool = field(False, "also score each held-out view after fitting its pose with the "
                                    "Gaussians frozen (BARF's protocol); the report gives both")
    test_pose_iters: int = field(4, "Gauss-Newton iterations per blur level and held-out view with "
                                 "--refine-test-poses", ge=1)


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
def background_haze(params: dict, views, background: torch.Tensor, margin: int = 3) -> float:
    """Mean rendered alpha of the Gaussians ``params`` (trainer names) over the pixels of
    ``views`` (photos with alpha) that lie more than ``margin`` px (Chebyshev) from every pixel
    whose photo alpha is 0.02 or more: haze where the photos show only background."""
    p = {n: t.detach() for n, t in params.items()}
    vals = []
    for v in views:
        out = rasterize(p["means"], p["quats"], p["log_scales"], p["opacity_logits"], (p["sh0"], p["shN"]),
                        v.K, v.cam_from_world, v.camera.width, v.camera.height, background=background)
        k = 2 * margin + 1
        far = torch.nn.functional.max_pool2d(v.alpha[None, None], k, 1, margin)[0, 0] < 0.02  # [H, W]
        vals.append(out.alpha.reshape(v.alpha.shape)[far])
    return float(torch.cat(vals).mean())


@torch.no_grad()
def evaluate_file(cfg: EvalConfig) -> dict:
    validate(cfg)
    background = background_of(cfg.background)
    scene = read_scene(cfg.scene, load_points=False)
    train_frames, test_frames = split_train_test(scene, cfg.test_every)
    if not test_frames:
        raise TesseraError("no held-out views to evaluate", cfg.scene)
    bg = background.rgb
    views = load_views(scene, cfg.downscale, bg, test_frames)
    g = read_ply(cfg.gaussians)
    out_dir = Path(cfg.out) if cfg.out else Path(cfg.gaussians).parent / "eval"
    with claim_output(out_dir, "eval", [cfg.scene, cfg.gaussians]):
        # the training cameras' extent, the trainer's: the test-time fit's units and steps
        # (one held-out view alone has no extent)
        extent = scene_extent([f.camera for f in train_frames or test_frames])
        return _evaluate(cfg, views, g, bg, out_dir, extent)


def test_time_cameras(render, views, iters: int, extent: float) -> list[torch.Tensor]:
    """Each held-out view's ``cam_from_world`` fitted with the scene frozen (``poses.fit_pose``);
    ``render(K, cam_from_world, width, height) -> rgb``."""
    from .poses import fit_pose

    out = []
    for v in views:
        w, h = v.camera.width, v.camera.height
        out.append(fit_pose(lambda K, V: render(K, V, w, h), v.K, v.cam_from_world, v.image, extent, iters))
    return out


def _evaluate(cfg: EvalConfig, views, g, bg, out_dir: Path, extent: float) -> dict:
    p = {n: t.detach() for n, t in params_from_gaussians(g, g.sh_degree).items()}

    def render(K, V, w, h):
        return rasterize(p["means"], p["quats"], p["log_scales"], p["opacity_logits"], sh_of(p), K, V, w, h,
                         background=torch.tensor(bg)).rgb

    fitted = None
    if cfg.refine_test_poses:
        fitted = test_time_cameras(render, views, cfg.test_pose_iters, extent)
    per_view = []
    for i, v in enumerate(views):
        rgb = render(v.K, v.cam_from_world, v.camera.width, v.camera.height)
        rec = dict(view=v.name, psnr=psnr(rgb, v.image), ssim=float(ssim(rgb, v.image)))
        if fitted is not None:
            rgb = render(v.K, fitted[i], v.camera.width, v.camera.height)
            rec.update(psnr_test_pose=psnr(rgb, v.image), ssim_test_pose=float(ssim(rgb, v.image)))
        per_view.append(rec)
        save_png(out_dir / "renders" / f"{v.name}.png", np.concatenate([v.image.numpy(), rgb.numpy()], 1))
    report = dict(psnr=float(np.mean([r["psnr"] for r in per_view])),
                  ssim=float(np.mean([r["ssim"] for r in per_view])), views=per_view,
                  gaussians=len(g), scene=str(cfg.scene), downscale=cfg.downscale)
    if fitted is not None:
        report.update(psnr_test_pose=float(np.mean([r["psnr_test_pose"] for r in per_view])),
                      ssim_test_pose=float(np.mean([r["ssim_test_pose"] for r in per_view])),
                      test_pose_iters=cfg.test_pose_iters)
    log_path = Path(cfg.gaussians).parent / "log.json"
    if log_path.is_file():
        plot_curve(json.loads(log_path.read_text()), out_dir / "training_curve.png")
        report["training_curve"] = str(out_dir / "training_curve.png")
    atomic_write_text(out_dir / "report.json", json.dumps(report, indent=2))
    return report
