"""How this process was started: the one place that reads torchrun's environment."""

from __future__ import annotations

import os


def torchrun() -> tuple[int, int] | None:
    """``(rank, world size)`` when this process was started by torchrun, else None."""
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ:
        return int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    return None


def rank() -> int:
    """This process's torchrun rank (0 when not under torchrun)."""
    launch = torchrun()
    return 0 if launch is None else launch[0]
