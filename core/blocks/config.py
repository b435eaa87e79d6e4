"""Settings of blockwise training: a ``TrainConfig`` for every block, plus the split and the
consensus. The command line is ``python -m core train`` with the same options as one trainer
and these (``--blocks``, ``--workers``, ``--overlap``, ``--timeout-s``, ``--consensus-*``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import field
from ..splat.trainer import TrainConfig
from .consensus import ConsensusConfig


@dataclass
class BlockwiseConfig:
    """Training a scene block by block (DOGS): K blocks over N worker processes."""

    train: TrainConfig = field(help="what every block's trainer does", flatten=True)
    blocks: int = field(1, "blockwise training: number of blocks K", ge=1)
    workers: int = field(1, "blockwise training: worker processes on this machine", ge=1)
    overlap: float = field(0.2, "blockwise training: block enlargement ratio on each side", ge=0)
    view_share: float = field(0.2, "blockwise training: a photo trains every block holding this share of the "
                                    "sparse points it sees, and the block holding most", gt=0, le=1)
    own_pixels: bool = field(False, "blockwise training: a block's loss reads only the pixels of its photos that "
                             "show its own box (16-px tiles, from the sparse points), and its steps render only "
                             "those and one ring of tiles (measured in the README: -0.53 dB on the oblique "
                             "200-photo town; on the wide one +0.13 dB, and one trainer's quality - 0.3 dB "
                             "in 0.56x its wall with 2 workers and --visibility-lr, 0.66x against a faster run "
                             "of the same trainer, 2026-12-25)")
    visibility_lr: bool = field(True, "blockwise training: a block's Gaussian lrs x sqrt(share of its sparse points "
                                "its photos see / share of the scene's sparse points one trainer's photos see), "
                                "so that Adam moves a Gaussian as far per photo that shows it as one trainer "
                                "would, and the position lr in the scene's units (blocks.train.block_lr_scales)")
    timeout_s: float = field(120.0, "blockwise training: a silent worker stops the run after this", gt=0)
    consensus: ConsensusConfig = field(ConsensusConfig, "how blocks see each other: a halo, or consensus of shared "
                                       "Gaussians (ADMM, or weighted averaging); by default chosen from the photos")

    @property
    def blockwise(self) -> bool:
        return self.blocks > 1 or self.workers > 1
