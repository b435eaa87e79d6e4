"""Cluster mapping across machines: ``python -m core sfm`` under ``torchrun``.

Rank 0 runs the whole pipeline. Where the adaptive pipeline maps its clusters it
broadcasts the cluster tasks (plain data: paths on a file system every machine mounts at
the same place) over torch.distributed (gloo), each rank maps its share (every world-th task,
in its own process pool of ``--workers``), and rank 0 gathers the results (model
paths). The other ranks only serve cluster rounds until rank 0 says it is done, also when
rank 0 fails, so no rank is left waiting.
"""

from __future__ import annotations

import dataclasses

from ..launch import init_gloo, torchrun
from .clusters import ClusterResult, ClusterTask, map_clusters


def launched() -> tuple[int, int] | None:
    """(rank, world size) when started by torchrun with more than one rank, else None."""
    launch = torchrun()
    return launch if launch is not None and launch[1] > 1 else None


class ClusterGroup:
    """The ranks of one SfM run (env:// rendezvous, as torchrun sets it up)."""

    def __init__(self, rank: int, world: int, workers: int, timeout_s: float):
        import torch.distributed as dist

        self.dist, self.rank, self.world, self.workers = dist, rank, world, workers
        init_gloo(rank, world, "env://", timeout_s)

    def _round(self, tasks: list[ClusterTask]) -> list[list[ClusterResult]] | None:
        mine = map_clusters(tasks[self.rank::self.world], self.workers)
        mine = [dataclasses.replace(r, rank=self.rank) for r in mine]
        gathered = [None] * self.world if self.rank == 0 else None
        self.dist.gather_object(mine, gathered, dst=0)
        return gathered

    def map(self, tasks: list[ClusterTask]) -> list[ClusterResult]:
        """Rank 0: every task mapped by some rank; results in task order."""
        self.dist.broadcast_object_list([tasks], src=0)
        by_index = {r.index: r for share in self._round(tasks) for r in share}
        return [by_index[t.index] for t in tasks]

    def serve(self) -> int:
        """Ranks > 0: map shares of cluster rounds until rank 0 ends; the clusters mapped. The
        group is destroyed however this ends (a lost peer too), not left to the interpreter's
        exit, where gloo's threads can abort the process (``launch.init_gloo``)."""
        done = 0
        try:
            while True:
                box = [None]
                self.dist.broadcast_object_list(box, src=0)
                if box[0] is None:
                    break
                done += len(box[0][self.rank::self.world])
                self._round(box[0])
        finally:
            self.dist.destroy_process_group()
        return done

    def close(self) -> None:
        """Rank 0: release the other ranks; the group is destroyed even if they are gone."""
        try:
            self.dist.broadcast_object_list([None], src=0)
        finally:
            self.dist.destroy_process_group()
