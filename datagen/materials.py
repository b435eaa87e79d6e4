"""Procedural material descriptions, drawn from a seeded generator (no bpy here).

A ``MaterialSpec`` says which texture pattern a surface gets and with which colours and
scales; ``shading.build_material`` turns it into Cycles nodes. Every pattern layers
noise and Voronoi detail over its colours so that surfaces carry features to match.
"""

from __future__ import annotations

import colorsys
import enum
from dataclasses import asdict, dataclass

import numpy as np


class Pattern(str, enum.Enum):
    """The texture layout a material's colours follow."""

    NOISE = "noise"  # fractal noise bands
    VORONOI = "voronoi"  # cells
    CHECKER = "checker"  # checkerboard of two noisy colours
    BRICK = "brick"  # bricks and mortar (facades, walls)
    WAVE = "wave"  # distorted stripes (wood-like)
    MAGIC = "magic"  # swirls


@dataclass
class MaterialSpec:
    """Everything that defines one procedural material."""

    pattern: Pattern
    colors: np.ndarray  # [4, 3] linear RGB in [0, 1], the colour ramp stops
    scale: float  # texture frequency, per metre
    detail: float  # noise octaves
    w: float  # texture-space offset, picks a different part of the noise fields per material
    roughness: float
    metallic: float
    bump: float  # bump strength in [0, 1]
    stepped: bool  # constant (True) or linear colour-ramp interpolation

    @property
    def mean_color(self) -> np.ndarray:
        """A representative colour ``[3]`` in [0, 1] (for sparse point colours)."""
        return self.colors.mean(0)

    def to_json(self) -> dict:
        d = asdict(self)
        d["pattern"] = self.pattern.value
        d["colors"] = self.colors.round(4).tolist()
        return d


def random_colors(rng: np.random.Generator, n: int = 4, hue: float | None = None) -> np.ndarray:
    """``n`` colours ``[n, 3]`` around one random hue, alternately light and dark (for contrast)."""
    base = rng.random() if hue is None else hue
    out = []
    for i in range(n):
        h = (base + rng.normal(scale=0.08) + (0.5 if i == n - 1 and rng.random() < 0.5 else 0.0)) % 1.0
        s, v = rng.uniform(0.25, 0.9), rng.uniform(0.1, 0.4) if i % 2 else rng.uniform(0.6, 0.95)
        out.append(colorsys.hsv_to_rgb(h, s, v))
    return np.array(out) ** 2.2  # roughly sRGB-picked colours, stored linear


def random_material(rng: np.random.Generator, size: float, pattern: Pattern | None = None,
                    hue: float | None = None) -> MaterialSpec:
    """A random material for a part about ``size`` metres across."""
    if pattern is None:
        pattern = list(Pattern)[rng.integers(len(Pattern))]
    return MaterialSpec(
        pattern=Pattern(pattern),
        colors=random_colors(rng, 4, hue),
        scale=float(rng.uniform(4.0, 12.0) / max(size, 1e-3)),
        detail=float(rng.uniform(3.0, 6.0)),
        w=float(rng.uniform(0.0, 100.0)),
        roughness=float(rng.uniform(0.3, 0.9)),
        metallic=float(rng.choice([0.0, 0.0, 0.0, 0.6])),
        bump=float(rng.uniform(0.1, 0.5)),
        stepped=bool(rng.random() < 0.3),
    )


def random_materials(rng: np.random.Generator, n: int, size: float) -> list[MaterialSpec]:
    """``n`` materials for the parts of one object, sharing a loose colour scheme."""
    hue = rng.random()
    return [random_material(rng, size, hue=(hue + rng.uniform(-0.25, 0.25)) % 1.0) for _ in range(n)]
