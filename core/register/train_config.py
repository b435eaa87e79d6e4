"""The options of ``python -m core register-train`` (light: the CLI imports it to build its parser)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..config import field

WEIGHTS = Path(__file__).with_name("weights.pt")  # the shipped weights of the learned registration


@dataclass
class RegisterTrainConfig:
    """Training the learned registration."""

    meshes: Path = field(help="folder of mesh .npz files (python -m datagen meshes --out DIR)")
    corpus: Path | None = field(None, "also learn from trained fields: a rendered object corpus (python -m datagen "
                                "objects --exclude-held-out ...) whose pairs' blocks are trained into --work")
    work: Path | None = field(None, "folder the corpus's trained fields are kept in (reused by later runs)")
    real_repeats: int = field(4, "times each trained pair is read, the voxel size and the surface cut jittered",
                              ge=1)
    surface_opacity_max: float = field(0.3, "each reading of a trained pair takes as surface the Gaussians of "
                                       "opacity ≥ a cut drawn uniformly between register's 0.05 and this (0.05: "
                                       "every reading as register reads): trained fields differ in how much of an "
                                       "object faint Gaussians hold", ge=0.05, le=1)
    out: Path = field(WEIGHTS, "weights file to write")
    seed: int = field(0, "seed of the pairs, the initialisation and the order")
    pairs: int = field(200, "synthetic training pairs", ge=2)
    epochs: int = field(12, "passes over the pairs", ge=1)
    lr: float = field(1e-3, "Adam learning rate", gt=0)
    samples: int = field(6000, "surface samples per mesh", ge=100)
    voxel: float = field(0.02, "voxel size as a fraction of the target's diagonal (as register uses)", gt=0)
