"""Registration pairs of a rendered object corpus (``python -m datagen objects``), trained.

Each object of such a corpus holds two blocks of views (``blocks/block_<b>/``: cameras
and sparse points in the block's own perturbed frame) and ``registration.json`` with the
truth ``block0_from_block1``. ``trained_pair`` trains both blocks with the settings the
registration benchmark measures on (small renders, ``steps`` steps from the block's
points, white background) and keeps them: the benchmark scores registration on them and
``register-train --corpus`` learns from them, so the two see fields made the same way.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import TesseraError

FIELD_STEPS = 1000  # training steps per block (the benchmark's and the learned model's fields)


def corpus_objects(corpus: Path) -> list[Path]:
    """The objects of a corpus with a registration pair, sorted by name."""
    objects = sorted(p.parent for p in Path(corpus).glob("objects/*/registration.json"))
    if not objects:
        raise TesseraError("no objects with registration pairs (python -m datagen objects --out DIR writes them)",
                           corpus)
    return objects


def pair_truth(obj: Path) -> np.ndarray:
    """``[4, 4]`` block0_from_block1: block 1 (the source) into block 0's frame."""
    return np.array(json.loads((obj / "registration.json").read_text())["block0_from_block1"], dtype=np.float64)


def train_block(scene: Path, out: Path, steps: int = FIELD_STEPS, random_background: bool = False) -> Path:
    """One block trained into ``out``, unless it is there (an interrupted earlier training
    is started over; ``train`` refuses a folder that is not its own output)."""
    from ..splat.strategy import DensifyConfig
    from ..splat.trainer import TrainConfig, train

    if (out / "gaussians.ply").is_file():
        return out
    densify = DensifyConfig(refine_start=min(500, steps // 6), refine_stop=int(0.6 * steps), reset_every=3000)
    train(TrainConfig(scene=scene, out=out, steps=steps, downscale=1, background="white",
                      random_background=random_background, checkpoint_every=10 ** 9, densify=densify))
    return out


def trained_pair(obj: Path, work: Path, steps: int = FIELD_STEPS, random_background: bool = False) -> tuple[Path, Path]:
    """``(block_0, block_1)`` trained output folders of an object, under ``work/<object>``."""
    return tuple(train_block(obj / "blocks" / f"block_{b}", work / obj.name / f"block_{b}", steps, random_background)
                 for b in range(2))
