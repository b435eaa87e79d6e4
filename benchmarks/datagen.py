"""Views per second of ``datagen objects`` at 256x256, with 1 and 2 render workers.

Run by hand from the checkout root (it is not a test), as a module so that the checkout's
``datagen`` package is the one imported::

    .venv/bin/python -m benchmarks.datagen [--count 4] [--views 8] [--samples 32] [--no-denoise]

Each setting renders the same corpus (same seed) into a fresh temporary folder; the time
includes starting the workers and writing every output, so it is what a user waits for.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from datagen import objects
from datagen.config import ObjectsConfig


def measure(workers: int, args: argparse.Namespace) -> float:
    """Views rendered per second with ``workers`` processes."""
    with tempfile.TemporaryDirectory(prefix="datagen-bench-") as tmp:
        cfg = ObjectsConfig(out=Path(tmp), count=args.count, views=args.views, resolution=args.resolution,
                            samples=args.samples, denoise=args.denoise, workers=workers, seed=0,
                            categories=args.categories)
        start = time.perf_counter()
        code = objects.main(cfg, progress=False)
        seconds = time.perf_counter() - start
    if code != 0:
        raise SystemExit(f"benchmark run with {workers} workers had failures")
    return args.count * args.views / seconds


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=4, help="objects")
    p.add_argument("--views", type=int, default=8, help="views per object")
    p.add_argument("--resolution", type=int, default=256)
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--denoise", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--categories", default="chair,vase,car,tree", help="comma-separated, cycled")
    args = p.parse_args()
    print(f"datagen objects: {args.count} objects x {args.views} views, {args.resolution}x{args.resolution}, "
          f"{args.samples} samples, denoise {'on' if args.denoise else 'off'}, {os.cpu_count()} CPUs")
    for workers in (1, 2):
        rate = measure(workers, args)
        print(f"  {workers} worker{'s' if workers > 1 else ' '}: {rate:6.2f} views/s")


if __name__ == "__main__":
    main()
