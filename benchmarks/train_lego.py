"""3DGS training on NeRF-synthetic lego at 200×200 (white background, every 8th view held
out): held-out PSNR/SSIM during training, seconds per step, and the background haze: the
mean rendered alpha over the held-out photos' pixels more than 3 px from any pixel the
photo does not show as transparent (``core.splat.evaluate.background_haze``).

    .venv/bin/python -m benchmarks.train_lego [--steps 5000] [--out out/bench_lego]
        [--downscale 4] [--backgrounds white,random]

``--backgrounds white,random`` trains twice in one process, on white and with
``random_background``, both scored on white.

Needs ../shared/data/lego beside the checkout. Target: ≥ 30 dB held-out PSNR within
5000 steps (the C++ CPU peer OpenSplat reaches about 23.8 dB after 2000 steps here).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from core.splat.strategy import DensifyConfig
from core.splat.evaluate import background_haze
from core.splat.trainer import TrainConfig, Trainer

ROOT = Path(__file__).resolve().parents[1]


def haze(trainer: Trainer) -> float:
    """``background_haze`` of the model on the held-out photos."""
    return background_haze(trainer.params, trainer.in_training_frame(trainer.test_views, held_out=True), trainer.bg)


def run(args, background: str) -> list[dict]:
    cfg = TrainConfig(scene=args.data, out=args.out / background, steps=args.steps, downscale=args.downscale,
                      background="white", random_background=background == "random", init_points=args.init_points,
                      densify=DensifyConfig(refine_stop=int(0.6 * args.steps), reset_every=3000))
    trainer = Trainer(cfg)
    size = trainer.train_views[0].camera
    print(f"lego {size.width}x{size.height}, background {background}: {len(trainer.train_views)} train / "
          f"{len(trainer.test_views)} held-out views, {len(trainer.params['means'])} initial Gaussians")
    rows, t_train = [], 0.0
    while trainer.step_count < cfg.steps:
        t0 = time.perf_counter()
        trainer.step()
        t_train += time.perf_counter() - t0
        if trainer.step_count % args.eval_every == 0 or trainer.step_count == cfg.steps:
            m = trainer.evaluate()
            row = dict(step=trainer.step_count, psnr=m["psnr"], ssim=m["ssim"], haze=haze(trainer),
                       gaussians=len(trainer.params["means"]), s_per_step=t_train / trainer.step_count)
            rows.append(row)
            print(f"step {row['step']:5d}  held-out PSNR {row['psnr']:.2f} dB  SSIM {row['ssim']:.4f}  "
                  f"haze {row['haze']:.3f}  {row['gaussians']} Gaussians  {row['s_per_step']:.3f} s/step",
                  flush=True)
    trainer.save_outputs()
    best = rows[-1]
    print(f"final ({background}): {best['psnr']:.2f} dB, haze {best['haze']:.3f} after {cfg.steps} steps "
          f"({'meets' if best['psnr'] >= 30 else 'misses'} the 30 dB target), {t_train / 60:.1f} min training")
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "lego")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_lego")
    ap.add_argument("--eval-every", type=int, default=1000)
    ap.add_argument("--init-points", type=int, default=20_000)
    ap.add_argument("--downscale", type=float, default=4)
    ap.add_argument("--backgrounds", default="white", help="comma-separated: white (on white), random "
                    "(random_background); each scored on white")
    args = ap.parse_args()
    if not args.data.is_dir():
        raise SystemExit(f"{args.data} is absent: this benchmark needs the reference data")
    names = args.backgrounds.split(",")
    if not set(names) <= {"white", "random"}:
        raise SystemExit(f"--backgrounds {args.backgrounds!r}: expected white and/or random")
    results = {name: run(args, name) for name in names}
    for name, rows in results.items():
        print(f"{name:6s}  held-out PSNR {rows[-1]['psnr']:.2f} dB  haze {rows[-1]['haze']:.3f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
