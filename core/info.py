"""``python -m core info PATH``: a summary of a PLY/.splat/.spz file, scene folder or COLMAP model."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from .errors import TesseraError
from .gaussians import Gaussians
from .io.transforms import Frame


def _bounds(points: np.ndarray) -> str:
    if len(points) == 0:
        return "bounds: (empty)"
    lo, hi = points.min(axis=0), points.max(axis=0)
    fmt = lambda v: "(" + ", ".join(f"{x:.3g}" for x in v) + ")"  # noqa: E731
    return f"bounds: min {fmt(lo)} max {fmt(hi)}"


def describe_gaussians(g: Gaussians, kind: str) -> list[str]:
    op = g.opacities
    return [
        f"{kind}: {len(g)} Gaussians, SH degree {g.sh_degree}",
        _bounds(g.means),
        f"opacity: median {np.median(op) if len(g) else 0:.3f}",
    ]


def describe_frames(frames: list[Frame]) -> list[str]:
    sizes = Counter(f"{f.camera.width}x{f.camera.height}" for f in frames)
    splits = Counter(f.split for f in frames)
    centers = np.array([f.camera.center for f in frames]).reshape(-1, 3)
    return [
        f"images: {len(frames)} ({', '.join(f'{n} {s}' for s, n in sorted(splits.items()))})",
        f"image size: {', '.join(f'{s} ({n})' for s, n in sizes.most_common())}",
        f"camera centres {_bounds(centers)}",
    ]


def describe(path: Path) -> list[str]:
    """Lines describing ``path``; raises ``TesseraError`` for anything unreadable."""
    from .io import ply, scene, splat, spz

    if not path.exists():
        raise TesseraError("does not exist", path)
    if path.is_file() and path.suffix.lower() == ".ply":
        return describe_gaussians(ply.read_ply(path), "3DGS PLY")
    if path.is_file() and path.suffix.lower() == ".splat":
        return describe_gaussians(splat.read_splat(path), ".splat")
    if path.is_file() and path.suffix.lower() == ".spz":
        g, h = spz.read_spz(path, with_header=True)
        aa = ", antialiased" if h.antialiased else ""
        return describe_gaussians(g, f".spz (version {h.version}{aa})")
    if path.is_dir() and any((path / f"cameras{s}").is_file() for s in (".bin", ".txt")):
        from .io.colmap import read_colmap

        m = read_colmap(path, path.parent / "images")
        return ["COLMAP model", *describe_frames(m.frames), f"sparse points: {len(m.points)}",
                "points " + _bounds(m.points)]
    if path.is_dir():
        s = scene.read_scene(path, load_points=scene.find_sparse(path) is not None)
        lines = ["scene folder", *describe_frames(s.frames)]
        if s.points is not None:
            lines.append(f"sparse points: {len(s.points)} ({s.sparse_dir.relative_to(path)})")
        if s.gaussians_path:
            lines += describe_gaussians(ply.read_ply(s.gaussians_path), "gaussians.ply")
        return lines
    raise TesseraError("unknown kind of file (expected .ply, .splat, .spz, a scene or COLMAP folder)", path)


def main(path: Path) -> int:
    for line in describe(Path(path)):
        print(line)
    return 0
