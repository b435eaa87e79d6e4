"""Rasterizer speed and memory on this machine.

    .venv/bin/python -m benchmarks.raster [--quick]      (from the checkout's root)

Prints, for 200×200 and 400×400 images with 10k and 100k Gaussians:
- forward+backward time of the compiled path and of the naive dense autograd reference
  (every tile's [pixels × Gaussians] tensors kept for autograd), run in the same process
  on the same inputs, and the speed-up; the dense path is skipped where its estimated
  memory would not fit;
- the full training step (render, loss, backward, Adam: ``Trainer.step``) at 200×200 with
  100k Gaussians, median seconds and peak memory (target ≤ 0.12 s and ≤ 500 MB), and the
  same step with pose refinement: ``adam`` (the rasterizer's pose gradient, target ≤ +15 %)
  and ``direct`` (a Gauss–Newton step from the render, no pose gradient), each with its ratio
  to the plain step measured in the same run.
Each case runs in a fresh subprocess so that its peak resident memory is its own.

Two scenes: ``surface`` (Gaussians on the surfaces of a sphere and a box, opaque as after
training: compositing stops after a few layers) and ``volume`` (uniform in a box, half
transparent: the worst case, as right after random initialisation).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def scene(kind: str, n: int, seed: int = 0):
    """Gaussians as float32 leaf tensors: means, quats, log_scales, opacity_logits, sh (deg 3)."""
    rng = np.random.default_rng(seed)
    if kind == "surface":
        m = n // 2
        sphere = rng.normal(size=(m, 3))
        sphere = 0.6 * sphere / np.linalg.norm(sphere, axis=1, keepdims=True) + [0.3, 0, 0]
        box = rng.uniform(-0.5, 0.5, (n - m, 3))
        axis = rng.integers(0, 3, n - m)
        box[np.arange(n - m), axis] = np.sign(rng.normal(size=n - m)) * 0.5
        means = np.concatenate([sphere, box - [0.4, 0, 0]])
        spacing = np.sqrt(4 * np.pi * 0.36 / m)  # mean distance between neighbours
        log_scales = np.log(spacing * rng.uniform(0.5, 1.5, (n, 3)))
        log_scales[:, 2] = np.log(spacing * 0.1)  # flat, as trained surface splats become
        logits = rng.normal(2.0, 1.5, n)
    else:
        means = rng.uniform(-1, 1, (n, 3))
        log_scales = rng.uniform(-5, -3, (n, 3))
        logits = rng.normal(0.0, 1.0, n)
    arrays = dict(means=means, quats=rng.normal(size=(n, 4)), log_scales=log_scales, opacity_logits=logits,
                  sh=rng.normal(scale=0.3, size=(n, 16, 3)))
    return {k: torch.tensor(v, dtype=torch.float32, requires_grad=True) for k, v in arrays.items()}


def camera(size: int):
    from core.cameras import intrinsics, rigid_inverse

    eye = np.array([2.4, 1.2, 1.4])
    z = -eye / np.linalg.norm(eye)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    world_from_cam[:3, 3] = eye
    K = intrinsics(1.1 * size, 1.1 * size, size / 2, size / 2)
    return (torch.tensor(K, dtype=torch.float32),
            torch.tensor(rigid_inverse(world_from_cam), dtype=torch.float32))


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_raster(kind, n, size, backend, reps):
    from core.splat.render import rasterize

    p = scene(kind, n)
    K, V = camera(size)
    target = torch.rand(size, size, 3, generator=torch.Generator().manual_seed(0))
    times = []
    for i in range(reps + 1):
        t0 = time.perf_counter()
        out = rasterize(p["means"], p["quats"], p["log_scales"], p["opacity_logits"], p["sh"], K, V,
                        size, size, background=torch.ones(3), backend=backend)
        ((out.rgb - target) ** 2).mean().backward()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[1:])  # the first call includes compilation


def dense_memory_estimate_mb(kind, n, size) -> float:
    """Entries × 256 pixels × ~40 float32 tensors kept by autograd."""
    from core.splat.render import _screen_space
    from core.splat.tiles import bin_gaussians

    p = scene(kind, n)
    K, V = camera(size)
    with torch.no_grad():
        m2d, _, _, _, dep, radii = _screen_space(p["means"], p["quats"], p["log_scales"], p["opacity_logits"],
                                                 p["sh"], K, V, size, size, 3, "numba")
    bins = bin_gaussians(m2d, radii, dep, size, size)
    longest = int(bins.offsets.diff().max())
    return bins.num_tiles * longest * 256 * 4 * 40 / 2**20


def time_train_step(kind, n, size, reps, poses: str | None = None):
    """Median seconds of ``Trainer.step`` and peak MB; ``poses``: a pose solver to refine the
    cameras with (updates from the first step), None for frozen cameras."""
    from core.cameras import Camera
    from core.gaussians import Gaussians
    from core.splat.choices import PoseSolver
    from core.splat.data import View
    from core.splat.poses import PoseConfig
    from core.splat.strategy import DensifyConfig
    from core.splat.trainer import TrainConfig, Trainer

    p = scene(kind, n)
    g = Gaussians(*(p[k].detach().numpy() for k in ("means", "quats", "log_scales", "opacity_logits", "sh")))
    K, V = camera(size)
    gen = torch.Generator().manual_seed(0)
    views = [View(f"v{i}", Camera(size, size, K.numpy(), V.numpy()), torch.rand(size, size, 3, generator=gen), None)
             for i in range(4)]
    pose = PoseConfig(solver=PoseSolver(poses or "direct"), start=0, warmup=0)
    cfg = TrainConfig(scene=Path("."), out=Path("."), steps=10**6, sh_every=1, refine_poses=poses is not None,
                      pose=pose, densify=DensifyConfig(refine_start=10**6, reset_every=10**6))
    before = peak_mb()
    trainer = Trainer(cfg, train_views=views, test_views=[], init=g)
    times = []
    for _ in range(reps + 3):
        t0 = time.perf_counter()
        trainer.step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[3:]), peak_mb() - before


def child(case: dict) -> dict:
    torch.manual_seed(0)
    if case["what"] == "raster":
        before = peak_mb()
        t = time_raster(case["kind"], case["n"], case["size"], case["backend"], case["reps"])
        return dict(case, seconds=t, peak_mb=peak_mb() - before)
    t, mem = time_train_step(case["kind"], case["n"], case["size"], case["reps"], case.get("poses"))
    return dict(case, seconds=t, peak_mb=mem)


def run_case(case: dict) -> dict:
    r = subprocess.run([sys.executable, "-m", "benchmarks.raster", "--child", json.dumps(case)], capture_output=True, text=True,
                       cwd=ROOT)
    if r.returncode != 0:
        return dict(case, error=r.stderr.strip().splitlines()[-1] if r.stderr else f"exit {r.returncode}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--child")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--dense-limit-mb", type=float, default=6000, help="skip the dense reference above this")
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return
    reps = 3 if args.quick else 7
    print(f"machine: {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"{'scene':8} {'N':>7} {'size':>8} | {'compiled s':>10} {'MB':>6} | {'dense s':>8} {'MB':>6} | speed-up")
    for kind in ("surface", "volume"):
        for n in (10_000, 100_000):
            for size in (200, 400):
                fast = run_case(dict(what="raster", kind=kind, n=n, size=size, backend="numba", reps=reps))
                est = dense_memory_estimate_mb(kind, n, size)
                if est <= args.dense_limit_mb:
                    dense = run_case(dict(what="raster", kind=kind, n=n, size=size, backend="dense", reps=2))
                else:
                    dense = dict(error=f"skipped: needs ~{est / 1024:.1f} GB")
                if "error" in dense:
                    d_txt, ratio = f"{dense['error']}", ""
                else:
                    d_txt = f"{dense['seconds']:8.3f} {dense['peak_mb']:6.0f}"
                    ratio = f"{dense['seconds'] / fast['seconds']:6.1f}x"
                print(f"{kind:8} {n:7d} {size:4d}x{size:<4d}| {fast['seconds']:10.3f} {fast['peak_mb']:6.0f} | "
                      f"{d_txt} | {ratio}", flush=True)
    print("\nfull training step (render, L1 + D-SSIM, backward, Adam), 200×200, 100k Gaussians, SH 3:")
    for kind in ("surface", "volume"):
        r = run_case(dict(what="train", kind=kind, n=100_000, size=200, reps=reps * 3))
        verdict = "meets" if r["seconds"] <= 0.12 and r["peak_mb"] <= 500 else "misses"
        print(f"  {kind:8} median {r['seconds']:.3f} s, peak {r['peak_mb']:.0f} MB "
              f"({verdict} the 0.12 s / 500 MB target)", flush=True)
        for solver in ("adam", "direct"):
            p = run_case(dict(what="train", kind=kind, n=100_000, size=200, reps=reps * 3, poses=solver))
            ratio = p["seconds"] / r["seconds"]
            target = f" ({'meets' if ratio <= 1.15 else 'misses'} the +15 % target)" if solver == "adam" else ""
            print(f"  {kind:8} + pose refinement ({solver:6}) median {p['seconds']:.3f} s, "
                  f"{100 * (ratio - 1):+.0f} % against the plain step{target}", flush=True)


if __name__ == "__main__":
    main()
