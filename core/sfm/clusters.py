"""Local SfM of one cluster: a worker function over plain data, so the same function runs
in a process pool (``map_clusters``), on every rank under torch.distributed (``distributed``)."""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import time
from dataclasses import dataclass
from pathlib import Path

from .mapping import MapperConfig


@dataclass
class ClusterTask:
    """Inputs of one cluster's incremental SfM (picklable)."""

    index: int
    database: Path  # shared COLMAP database (read only)
    image_dir: Path
    names: list[str]  # images of the cluster, overlap included
    out: Path  # folder the cluster's model is written to
    mapper: MapperConfig


@dataclass
class ClusterResult:
    """Where a cluster's model was written (None: mapping failed) and how many images it has."""

    index: int
    model: Path | None
    registered: int
    rank: int = 0  # the torch.distributed rank that mapped it (0 without torchrun)


def reconstruct_cluster(task: ClusterTask) -> ClusterResult:
    """Incremental SfM of the cluster's images; the largest model is written to ``task.out/model``."""
    from .mapping import map_incremental

    rec = _retry_locked(lambda: map_incremental(task.database, task.image_dir, task.out / "mapper", task.mapper,
                                                task.names), task.index)
    if rec is None or rec.num_reg_images() < 3:
        return ClusterResult(task.index, None, 0 if rec is None else rec.num_reg_images())
    model = task.out / "model"
    model.mkdir(parents=True, exist_ok=True)
    rec.write_binary(str(model))
    return ClusterResult(task.index, model, rec.num_reg_images())


def _retry_locked(run, index: int, tries: int = 8):
    """``run()``, retried while the shared database is locked by another worker opening it.

    COLMAP opens the database for writing (it creates missing tables), so workers that open
    it at the same moment can fail with "database is locked" / "No registered database
    factory succeeded"; the lock lasts only while opening. Backoff with a per-task offset.
    """
    for attempt in range(tries):
        try:
            return run()
        except RuntimeError as e:
            if "database" not in str(e).lower() or attempt == tries - 1:
                raise
            time.sleep(0.1 * (2**attempt) * (1 + 0.37 * (index % 5)))
    raise AssertionError("unreachable")


def map_clusters(tasks: list[ClusterTask], workers: int, done=None) -> list[ClusterResult]:
    """Every task, in ``workers`` spawned processes (1: in this process); results in task order.
    ``done(k)`` is called as the k-th cluster finishes (progress)."""
    done = done or (lambda k: None)
    if workers <= 1 or len(tasks) <= 1:
        out = []
        for t in tasks:
            out.append(reconstruct_cluster(t))
            done(len(out))
        return out
    context = multiprocessing.get_context("spawn")  # no fork after COLMAP's threads have started
    with concurrent.futures.ProcessPoolExecutor(min(workers, len(tasks)), mp_context=context) as pool:
        futures = [pool.submit(reconstruct_cluster, t) for t in tasks]
        for k, _ in enumerate(concurrent.futures.as_completed(futures), start=1):
            done(k)
        return [f.result() for f in futures]

