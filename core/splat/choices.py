"""The splatting engine's choices as enums: rasterizer backend, torch device, background,
pose solver.

numpy only (no torch), so that the add-on builds its menus from the same members."""

from __future__ import annotations

import enum

import numpy as np


class Choice(str, enum.Enum):
    """A command-line choice: its value is what the user types, and what ``str`` shows."""

    def __str__(self) -> str:  # argparse shows choices by str()
        return self.value


class Backend(Choice):
    """Rasterizer backend. ``numba``: fused CPU kernels (default on CPU); ``torch``: the plain
    torch twin; ``dense``: the naive all-tiles reference (autograd); ``gsplat``: CUDA."""

    NUMBA = "numba"
    TORCH = "torch"
    DENSE = "dense"
    GSPLAT = "gsplat"

    @classmethod
    def of(cls, value: "Backend | str") -> "Backend":
        """``value`` as a member; a ValueError naming the choices otherwise."""
        try:
            return cls(value)
        except ValueError:
            raise ValueError(f"unknown rasterizer backend {value!r}, expected one of "
                             f"{', '.join(m.value for m in cls)}") from None


def default_backend() -> Backend:
    """``numba`` where it is installed, else the torch twin (on CPU tensors)."""
    try:
        import numba  # noqa: F401

        return Backend.NUMBA
    except ImportError:
        return Backend.TORCH


class Device(Choice):
    """Torch device of the parameters and images."""

    CPU = "cpu"
    CUDA = "cuda"
    MPS = "mps"

    @property
    def description(self) -> str:
        """One line for menus (the add-on's preferences)."""
        return {Device.CPU: "Run jobs on the CPU", Device.CUDA: "NVIDIA GPU (gsplat)",
                Device.MPS: "Apple GPU"}[self]


class Background(Choice):
    """The colour behind the Gaussians (and under transparent photos)."""

    WHITE = "white"
    BLACK = "black"

    @property
    def rgb(self) -> np.ndarray:
        return np.full(3, 1.0 if self is Background.WHITE else 0.0, np.float32)


class PoseSolver(Choice):
    """How ``--refine-poses`` moves a camera at each visit. ``direct``: a Gauss–Newton step of
    photometric direct alignment from the render's image gradient and depth; ``adam``: the
    rasterizer's pose gradient in Adam (BARF's recipe)."""

    DIRECT = "direct"
    ADAM = "adam"
