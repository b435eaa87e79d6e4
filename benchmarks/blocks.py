"""Blockwise training: 1 process × 2 threads against 2 processes × 1 thread (4 blocks),
seam quality with and without consensus, the single trainer on the whole scene (DOGS's
baseline: the same steps, and the blocks' total steps), and a projection to several machines.

    .venv/bin/python -m benchmarks.blocks [--scene DIR] [--steps N]

``--scene`` takes a scene folder with a sparse model (e.g. a datagen ``scene`` render);
without it a synthetic aerial strip (flat coloured splats on an 8 × 2 ground strip, 48
nadir views at 64×64, rendered by core's rasterizer) is made in ``out/bench_blocks``.
Prints wall time and held-out PSNR per configuration (target: 2 processes ≥ 1.3× faster
at ≤ 0.3 dB loss), PSNR on held-out views that straddle block borders, and the model
and inputs of the multi-machine projection (one machine is all there is to measure).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from core.blocks.config import BlockwiseConfig
from core.blocks.consensus import ConsensusConfig
from core.blocks.train import make_plan, train_blocks
from core.cameras import Camera, intrinsics, rigid_inverse
from core.gaussians import Gaussians
from core.io.colmap import SparseModel, write_colmap
from core.io.scene import read_scene
from core.io.transforms import Frame, write_transforms
from core.splat.data import split_train_test
from core.splat.evaluate import EvalConfig, evaluate_file
from core.splat.render import rasterize
from core.splat.strategy import DensifyConfig
from core.splat.trainer import TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]


def nadir(eye: np.ndarray, size: int) -> Camera:
    """A camera at ``eye`` looking straight down, image rows along −y."""
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]).T
    world_from_cam[:3, 3] = eye
    return Camera(size, size, intrinsics(0.9 * size, 0.9 * size, size / 2, size / 2), rigid_inverse(world_from_cam))


def synthetic_strip(root: Path, n: int = 6000, views: int = 48, size: int = 64, seed: int = 0) -> Path:
    from PIL import Image

    if (root / "transforms.json").is_file():
        return root
    rng = np.random.default_rng(seed)
    g = Gaussians.random(n, sh_degree=0, seed=seed)
    g.means = np.c_[rng.uniform(-4, 4, n), rng.uniform(-1, 1, n), rng.normal(0, 0.02, n)].astype(np.float32)
    g.log_scales = np.c_[rng.uniform(-3.4, -2.6, (n, 2)), np.full(n, -4.5)].astype(np.float32)
    g.opacity_logits = np.full(n, 3.0, np.float32)
    t = [torch.tensor(a) for a in (g.means, g.quats, g.log_scales, g.opacity_logits, g.sh)]
    frames = []
    for i in range(views):
        x = -3.8 + 7.6 * (i // 2) / (views // 2 - 1)
        cam = nadir(np.array([x, 0.45 * (1 if i % 2 else -1), 1.3]), size)
        out = rasterize(*t, torch.tensor(cam.K, dtype=torch.float32),
                        torch.tensor(cam.cam_from_world, dtype=torch.float32), size, size, background=torch.ones(3))
        path = root / "images" / f"{i:03d}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray((out.rgb.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)).save(path)
        frames.append(Frame(path, cam, "test" if i % 8 == 3 else "train"))
    write_transforms(root / "transforms.json", frames)
    pts = g.means + rng.normal(scale=0.01, size=g.means.shape)
    write_colmap(root / "sparse" / "0", SparseModel(frames, pts, np.clip(g.base_colors * 255, 0, 255).astype(np.uint8)),
                 root / "images")
    return root


def straddling(cfg: BlockwiseConfig, scene) -> set[str]:
    """Held-out views whose visible sparse points fall in ≥ 2 blocks (≥ 10 % each)."""
    train_f, test_f = split_train_test(scene, cfg.train.test_every)
    plan = make_plan(cfg, scene, train_f)
    names = set()
    for f in test_f:
        uv, z = f.camera.project(scene.points)
        vis = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < f.camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < f.camera.height)
        share = [plan.part.inside(scene.points[vis], b, enlarged=False).mean() for b in range(len(plan.blocks))]
        if sum(s >= 0.1 for s in share) >= 2:
            names.add(f.image_path.stem)
    return names


def run(cfg: BlockwiseConfig | TrainConfig) -> dict:
    """Wall time and held-out PSNR (mean and per view) of one blockwise run, or of the single
    trainer on the whole scene (DOGS's baseline)."""
    t0 = time.perf_counter()
    if isinstance(cfg, TrainConfig):
        train(cfg)
        ply = Path(cfg.out) / "gaussians.ply"
    else:
        ply = train_blocks(cfg)
    wall = time.perf_counter() - t0
    tc = cfg if isinstance(cfg, TrainConfig) else cfg.train
    rep = evaluate_file(EvalConfig(scene=tc.scene, gaussians=ply, background=tc.background))
    return dict(wall=wall, psnr=rep["psnr"], views={v["view"]: v["psnr"] for v in rep["views"]})


def projection(step_s: float, steps: int, rounds: int, payload: float):
    """Ring all-reduce: each machine sends and receives 2 (M − 1)/M × payload per round."""
    print("\nprojection, one block per machine (K = M), same steps per block:")
    print(f"  inputs: per-block step {step_s * 1000:.1f} ms (2-process wall / steps / 2 blocks each, 1 thread), "
          f"{steps} steps, "
          f"{rounds} consensus rounds, all-reduce payload {payload / 1e6:.2f} MB per round (measured S × P)")
    print("  model: wall = steps × step + rounds × (2 (M−1)/M × payload / bandwidth + 2 (M−1) × 50 µs)")
    for m in (4, 8, 16):
        line = []
        for gbit in (1, 10):
            comm = rounds * (2 * (m - 1) / m * payload * 8 / (gbit * 1e9) + 2 * (m - 1) * 50e-6)
            line.append(f"{gbit:2d} Gbit/s {steps * step_s + comm:7.1f} s (comm {comm:5.2f} s)")
        print(f"  M = {m:2d}: " + "   ".join(line))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", type=Path)
    ap.add_argument("--steps", type=int, default=600)
    args = ap.parse_args()
    scene_dir = args.scene or synthetic_strip(ROOT / "out" / "bench_blocks" / "strip")
    out = ROOT / "out" / "bench_blocks"
    base = dict(scene=scene_dir, steps=args.steps, sh_degree=1, checkpoint_every=10**6,
                densify=DensifyConfig(refine_start=100, refine_every=50, refine_stop=args.steps // 2,
                                      reset_every=10**6))

    base4 = dict(base, steps=4 * args.steps)  # the blocks' total steps, in one trainer
    base4["densify"] = DensifyConfig(refine_start=100, refine_every=50, refine_stop=2 * args.steps, reset_every=10**6)

    def blockwise(out_dir, workers, threads, consensus=ConsensusConfig(interval=20)):
        return BlockwiseConfig(TrainConfig(out=out_dir, threads=threads, **base), blocks=4, workers=workers,
                               consensus=consensus)

    configs = {
        "1 process x 2 threads": blockwise(out / "p1t2", 1, 2),
        "2 processes x 1 thread": blockwise(out / "p2t1", 2, 1),
        "2 processes, no consensus": blockwise(out / "nocons", 2, 1, ConsensusConfig(start=10**9)),
        f"single trainer, {args.steps} steps": TrainConfig(out=out / "single", threads=2, **base),
        f"single trainer, {4 * args.steps} steps": TrainConfig(out=out / "single4", threads=2, **base4),
    }
    results = {name: run(cfg) for name, cfg in configs.items()}
    scene = read_scene(scene_dir)
    seam = straddling(configs["1 process x 2 threads"], scene)
    print(f"scene {scene_dir}: {len(scene.frames)} views, {len(scene.points)} sparse points, 4 blocks, "
          f"{args.steps} steps per block")
    for name, r in results.items():
        seam_psnr = np.mean([r["views"][v] for v in seam]) if seam else float("nan")
        print(f"  {name:28s} wall {r['wall']:7.1f} s  held-out PSNR {r['psnr']:.2f} dB  "
              f"seam views ({len(seam)}) {seam_psnr:.2f} dB")
    a, b = results["1 process x 2 threads"], results["2 processes x 1 thread"]
    ok = a["wall"] / b["wall"] >= 1.3 and a["psnr"] - b["psnr"] <= 0.3
    print(f"  speed-up {a['wall'] / b['wall']:.2f}x at {a['psnr'] - b['psnr']:+.2f} dB loss "
          f"({'meets' if ok else 'misses'} the 1.3x / 0.3 dB target)")
    state = torch.load(out / "p2t1" / "blocks" / "consensus_rank0.pt", weights_only=False)["consensus"]
    z = state["z_prev"]
    payload = (z.numel() + z.shape[0] + 2) * 8 if z is not None else 0
    projection(b["wall"] / args.steps / 2, args.steps, len(state["history"]), payload)


if __name__ == "__main__":
    main()
