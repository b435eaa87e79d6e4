"""3DGS training on NeRF-synthetic lego at 200×200 (white background, every 8th view held
out): held-out PSNR/SSIM during training and seconds per step.

    .venv/bin/python -m benchmarks.train_lego [--steps 5000] [--out out/bench_lego]

Needs ../shared/data/lego beside the checkout. Target: ≥ 30 dB held-out PSNR within
5000 steps (the C++ CPU peer OpenSplat reaches about 23.8 dB after 2000 steps here).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from core.splat.strategy import DensifyConfig
from core.splat.trainer import TrainConfig, Trainer

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "lego")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_lego")
    ap.add_argument("--eval-every", type=int, default=1000)
    ap.add_argument("--init-points", type=int, default=20_000)
    args = ap.parse_args()
    if not args.data.is_dir():
        raise SystemExit(f"{args.data} is absent: this benchmark needs the reference data")
    cfg = TrainConfig(scene=args.data, out=args.out, steps=args.steps, downscale=4, background="white",
                      init_points=args.init_points,
                      densify=DensifyConfig(refine_stop=int(0.6 * args.steps), reset_every=3000))
    trainer = Trainer(cfg)
    print(f"lego 200x200: {len(trainer.train_views)} train / {len(trainer.test_views)} held-out views, "
          f"{len(trainer.params['means'])} initial Gaussians")
    rows, t_train = [], 0.0
    while trainer.step_count < cfg.steps:
        t0 = time.perf_counter()
        trainer.step()
        t_train += time.perf_counter() - t0
        if trainer.step_count % args.eval_every == 0 or trainer.step_count == cfg.steps:
            m = trainer.evaluate()
            row = dict(step=trainer.step_count, psnr=m["psnr"], ssim=m["ssim"],
                       gaussians=len(trainer.params["means"]), s_per_step=t_train / trainer.step_count)
            rows.append(row)
            print(f"step {row['step']:5d}  held-out PSNR {row['psnr']:.2f} dB  SSIM {row['ssim']:.4f}  "
                  f"{row['gaussians']} Gaussians  {row['s_per_step']:.3f} s/step", flush=True)
    trainer.save_outputs()
    best = rows[-1]
    print(f"final: {best['psnr']:.2f} dB after {cfg.steps} steps "
          f"({'meets' if best['psnr'] >= 30 else 'misses'} the 30 dB target), {t_train / 60:.1f} min training")
    (args.out / "bench.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
