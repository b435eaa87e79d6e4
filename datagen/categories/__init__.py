"""The procedural object categories: each a function ``(rng) -> Mesh`` whose shape varies with the seed.

Builders register themselves with ``@category``; ``build_object`` is the one way in.
Meshes stand on z = 0 (Blender's Z-up world), centred on the z axis, in metres, and
number their material slots from 0 (one slot per kind of part: legs, seat, ...).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from core.errors import TesseraError

from ..shapes import Mesh, standing

Builder = Callable[[np.random.Generator], Mesh]
_REGISTRY: dict[str, Builder] = {}


def category(name: str):
    """Register a builder under ``name``."""
    def register(fn: Builder) -> Builder:
        assert name not in _REGISTRY, name
        _REGISTRY[name] = fn
        return fn
    return register


def categories() -> list[str]:
    """All category names, sorted."""
    _load()
    return sorted(_REGISTRY)


def held_out_categories() -> list[str]:
    """Every 4th category: never in the registration model's training meshes, only in its
    benchmark (so that it is measured on shapes it has not seen)."""
    return categories()[3::4]


def build_object(name: str, rng: np.random.Generator) -> Mesh:
    """The mesh of one object of category ``name`` drawn with ``rng``."""
    _load()
    if name not in _REGISTRY:
        raise TesseraError(f"unknown category {name!r}; known: {', '.join(sorted(_REGISTRY))}")
    return standing(_REGISTRY[name](rng))


def _load() -> None:
    from . import furniture, household, outdoor, vehicles  # noqa: F401  (they register)
