"""How this process was started: the one place that reads torchrun's environment."""

from __future__ import annotations

import contextlib
import os
import re

from .errors import TesseraError


def torchrun() -> tuple[int, int] | None:
    """``(rank, world size)`` when this process was started by torchrun, else None."""
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ:
        return int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    return None


def rank() -> int:
    """This process's torchrun rank (0 when not under torchrun)."""
    launch = torchrun()
    return 0 if launch is None else launch[0]


def lost_peer(e: BaseException) -> bool:
    """Whether ``e`` is torch.distributed's communication failing (a peer process or machine
    gone, or silent past the timeout) rather than a bug in this rank."""
    import torch.distributed as dist

    return isinstance(e, dist.DistError) or (isinstance(e, RuntimeError) and "gloo" in str(e))


@contextlib.contextmanager
def peers_reported(what: str, then, path=None):
    """A lost peer inside the block ends this rank with one line (``TesseraError``, exit 2)
    naming the rank, what it was doing, the transport's reason and ``then()`` (what the user
    does next), in place of gloo's traceback."""
    try:
        yield
    except RuntimeError as e:
        if not lost_peer(e):
            raise
        r, world = torchrun() or (0, 1)
        raise TesseraError(f"rank {r} of {world} lost contact with the other ranks during {what} "
                           f"({_reason(e)}); {then()}", path) from None


def _reason(e: BaseException) -> str:
    """gloo's message without its source location and advice: 'Read error [127.0.0.1]:42409:
    Connection reset by peer'."""
    text = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    text = re.sub(r"^\[[^\]]*\.(cc|cpp|h):\d+\]\s*", "", text)
    return text.split(". ")[0].rstrip(".")


def init_gloo(rank: int, world: int, init_method: str | None, timeout_s: float) -> None:
    """``torch.distributed``'s default group over gloo, with ``torch._dynamo`` imported first.

    Imported after the group exists (the first ``torch.optim.Adam`` imports it), dynamo keeps
    ten references to the default group that ``destroy_process_group`` does not drop (torch
    2.13), so gloo's worker threads are never joined: one of them may free the last
    collective's tensors while Python shuts down, which aborts the process (SIGABRT in place
    of the one-line error and exit 2: 1 of 10 two-rank resume refusals, 2026-12-25). Imported
    first, it holds none and ``destroy_process_group`` joins the threads. The import took 1.4 s
    here (SfM's ranks create no optimizer: for them it is only a guard)."""
    from datetime import timedelta

    import torch._dynamo  # noqa: F401  (before the group: see above)
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=init_method, rank=rank, world_size=world,
                            timeout=timedelta(seconds=timeout_s))
