"""The COLMAP mappers exposed as they are: incremental (COLMAP), global (GLOMAP) and
COLMAP's hierarchical mapper (clusters mapped incrementally and merged; its own clustering).

Each maps the images of a database (or a subset ``names``) and returns the largest
reconstruction; the image ids of the result are the database's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import TesseraError


@dataclass
class MapperConfig:
    """What the mappers need from ``SfmConfig``, picklable for worker processes."""

    threads: int = -1  # threads per mapper (-1: all cores)
    min_inliers: int = 15  # verified matches for a pair to count
    seed: int = 0  # random seed
    refine_intrinsics: bool = True  # False: keep the database's (already estimated) intrinsics


def incremental_options(cfg: MapperConfig, names: list[str] | None = None):
    import pycolmap

    o = pycolmap.IncrementalPipelineOptions()
    o.num_threads = cfg.threads
    o.random_seed = cfg.seed
    o.min_num_matches = cfg.min_inliers
    o.mapper.init_min_num_inliers = min(100, 4 * cfg.min_inliers)
    o.ba_refine_focal_length = o.ba_refine_extra_params = cfg.refine_intrinsics
    o.multiple_models = True
    if names:
        o.image_names = list(names)
    return o


def global_options(cfg: MapperConfig, names: list[str] | None = None):
    import pycolmap

    o = pycolmap.GlobalPipelineOptions()
    o.num_threads = cfg.threads
    o.random_seed = cfg.seed
    o.min_num_matches = cfg.min_inliers
    if names:
        o.image_names = list(names)
    return o


def largest(recs: dict):
    """The reconstruction with the most registered images, or None."""
    if not recs:
        return None
    return max(recs.values(), key=lambda r: r.num_reg_images())


def map_incremental(db_path: Path, image_dir: Path, work: Path, cfg: MapperConfig,
                    names: list[str] | None = None):
    """COLMAP incremental mapping; the largest model, or None if none could be started."""
    import pycolmap

    work.mkdir(parents=True, exist_ok=True)
    return largest(pycolmap.incremental_mapping(db_path, image_dir, work, incremental_options(cfg, names)))


def map_global(db_path: Path, image_dir: Path, work: Path, cfg: MapperConfig, names: list[str] | None = None):
    """GLOMAP global mapping; the largest model, or None."""
    import pycolmap

    from .logs import log_flags_kept

    work.mkdir(parents=True, exist_ok=True)
    with log_flags_kept():
        return largest(pycolmap.global_mapping(db_path, image_dir, work, global_options(cfg, names)))


def map_hierarchical(db_path: Path, image_dir: Path, work: Path, cfg: MapperConfig, workers: int,
                     cluster_size: int):
    """COLMAP's hierarchical mapper (``workers`` clusters at a time, leaves of at most
    ``cluster_size`` images); the largest model, or None."""
    import pycolmap

    o = pycolmap.HierarchicalPipelineOptions()
    o.num_threads = cfg.threads
    o.num_workers = workers
    o.incremental_options = incremental_options(cfg)
    o.clustering_options.leaf_max_num_images = cluster_size
    work.mkdir(parents=True, exist_ok=True)
    return largest(pycolmap.hierarchical_mapping(db_path, image_dir, work, o))


def require(rec, method: str, n_images: int):
    """``rec`` unless the mapper found nothing (a user-facing error naming what to try)."""
    if rec is None or rec.num_reg_images() < 2:
        raise TesseraError(f"{method} mapping registered no model from {n_images} photos: too few "
                           "verified matches (photos need overlap and texture; try --min-inliers lower)")
    return rec
