"""``run_sfm``: photos in, scene folder out (features, pairs, matching, mapping, output)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ..config import validate
from ..errors import TesseraError
from ..io.outdir import WORK, claim_output
from ..launch import peers_reported
from .align import LOOSE_ROLL_DEG, AlignConfig, align_sim3, roll_uncertainty_deg
from .config import Method, SfmConfig
from .distributed import ClusterGroup, launched
from .inputs import Photos, find_photos
from .logs import colmap_logs
from .mapping import MapperConfig, map_global, map_hierarchical, map_incremental, require
from .coverage import coverage, coverage_warnings
from .matching import database_stats, extract, match, view_graph
from .output import write_scene
from .pairs import choose_pairs
from .poses import camera_poses, centers, to_pycolmap
from .prior_ba import prior_bundle_adjustment
from .priors import read_priors
from .retrieval import retrieval_pairs
from .report import Report, json_lines, reconstruction_stats


def prior_array(names: list[str], priors: dict[str, np.ndarray]) -> np.ndarray | None:
    """Prior positions ``[N, 3]`` of ``names`` (NaN rows where none), or None without priors."""
    if not priors:
        return None
    return np.array([priors.get(n, np.full(3, np.nan)) for n in names], np.float64)


def features_and_matches(db: Path, work: Path, photos: Photos, priors: dict, cfg: SfmConfig,
                         report: Report) -> None:
    """Fill database ``db``: SIFT features, chosen pairs matched and verified."""
    with report.stage("extraction"):
        extract(db, photos, cfg)
    with report.stage("pairs"):
        similar = None
        if len(photos.names) > cfg.exhaustive_max and cfg.retrieval > 0:
            similar = retrieval_pairs(db, photos.names, cfg.retrieval, cfg.seed)
        pairs, stats = choose_pairs(len(photos.names), prior_array(photos.names, priors), cfg.exhaustive_max,
                                    cfg.knn, cfg.sequential, cfg.max_pair_distance, similar)
    report.stats["pairs"] = stats | {"matched": int(len(pairs))}
    with report.stage("matching"):
        match(db, photos.names, pairs, work, cfg)
    report.stats["database"] = database_stats(db)


def map_scene(db: Path, image_dir: Path, names: list[str], priors: dict, work: Path, cfg: SfmConfig,
              report: Report, cluster_mapper=None):
    """The chosen backend's reconstruction of the database's images (pycolmap Reconstruction);
    ``cluster_mapper``: how adaptive maps its clusters (see ``map_adaptive``)."""
    mcfg = MapperConfig(cfg.threads, cfg.min_inliers, cfg.seed)
    method = cfg.method
    if method is Method.ADAPTIVE and len(names) <= cfg.single_max:  # clusters cannot pay off
        method = Method.INCREMENTAL
        report.stats["adaptive_path"] = f"one incremental model ({len(names)} photos <= --single-max {cfg.single_max})"
    elif method is Method.ADAPTIVE:
        report.stats["adaptive_path"] = "clusters"
    if method is Method.ADAPTIVE:  # times its own stages
        from .adaptive import map_adaptive

        rec = map_adaptive(db, image_dir, names, priors, work / "adaptive", cfg, report, cluster_mapper)
    elif method is Method.HIERARCHICAL:
        with report.stage("mapping"):
            rec = map_hierarchical(db, image_dir, work / method.value, mcfg, cfg.workers, cfg.cluster_size)
    else:
        mapper = map_incremental if method is Method.INCREMENTAL else map_global
        with report.stage("mapping"):
            rec = mapper(db, image_dir, work / method.value, mcfg)
    return require(rec, cfg.method.value, len(names))


def georegister(rec, priors: dict[str, np.ndarray]) -> tuple[float, float] | None:
    """Move ``rec`` into the priors' metric frame (adaptive Sim3 RANSAC on camera centres);
    returns the median prior residual (metres) and how loosely the priors fix the rotation
    about their principal axis (degrees, ``roll_uncertainty_deg``), or None when it could
    not be placed."""
    poses = camera_poses(rec)
    names = [n for n in poses if n in priors]
    if len(names) < 3:
        return None
    target = np.array([priors[n] for n in names])
    spread = float(np.median(np.linalg.norm(target - np.median(target, 0), axis=1))) or 1.0
    result = align_sim3(centers(poses, names), target, AlignConfig(threshold=0.1 * spread, seed=0))
    if result is None:
        return None
    rec.transform(to_pycolmap(result.target_from_source))
    return float(np.median(result.residuals[result.inliers])), roll_uncertainty_deg(target, result)


def roll_warning(stats: dict) -> list[str]:
    """A warning when the priors, near a line, leave the model's rotation about it loose."""
    roll = stats.get("prior_roll_uncertainty_deg")
    if roll is None or roll <= LOOSE_ROLL_DEG:
        return []
    return [f"the position priors lie near a line (one street?): they fix the model's rotation about it only "
            f"to about {roll:.0f} deg, so its roll in the priors' frame may be off"]


def run_sfm(cfg: SfmConfig) -> dict:
    """Reconstruct ``cfg.images`` into scene folder ``cfg.out``; returns the report (also report.json).

    Under torchrun (several ranks) rank 0 runs the pipeline and the adaptive method's
    clusters are mapped by every rank (``distributed``); the other ranks return
    ``{"rank": r, "clusters_mapped": n}``. Paths must be the same on every machine."""
    check_config(cfg)
    launch = launched()
    if launch is None:
        return _run_sfm(cfg, None)
    with peers_reported("SfM", lambda: "start every launcher again with the same command", cfg.out):
        group = ClusterGroup(*launch, cfg.workers, cfg.rank_timeout_s)
        if group.rank != 0:
            return {"rank": group.rank, "clusters_mapped": group.serve()}
        try:
            return _run_sfm(cfg, group.map)
        finally:
            group.close()


def _run_sfm(cfg: SfmConfig, cluster_mapper) -> dict:
    report = Report(progress=json_lines if cfg.progress_json else None)
    with report.stage("inputs"):
        photos = find_photos(cfg.images)
        priors = read_priors(cfg.priors, photos.root, photos.names, photos.skipped)
    report.stats.update(method=cfg.method.value, photos=len(photos.names), skipped=photos.skipped,
                        priors=len(priors))
    inputs = [cfg.images] + ([cfg.priors.file] if cfg.priors.file else [])
    with claim_output(cfg.out, "sfm", inputs, inside_ok=False):
        result = _reconstruct(cfg, photos, priors, report, cluster_mapper)
    report.finished()
    require_coverage(result, cfg)
    return result


def require_coverage(report: dict, cfg: SfmConfig) -> None:
    """``TesseraError`` (exit status 2) when fewer than ``--min-registered`` of the photos were
    registered; the scene folder of those that were is written already."""
    cov = report["coverage"]
    if cov["registered"] < cfg.min_registered * cov["photos"]:
        why = "; ".join(report["warnings"]) or "see report.json"
        raise TesseraError(f"registered {cov['registered']}/{cov['photos']} photos, below --min-registered "
                           f"{cfg.min_registered:g} ({why}); the scene of the registered ones is written", cfg.out)


def _reconstruct(cfg: SfmConfig, photos: Photos, priors: dict, report: Report, cluster_mapper) -> dict:
    """Features to scene folder, in the claimed output's work folder; COLMAP logs in OUT/logs."""
    work, db = Path(cfg.out) / WORK, Path(cfg.out) / WORK / "database.db"
    work.mkdir()
    try:
        with colmap_logs(Path(cfg.out) / "logs", cfg.verbose):
            features_and_matches(db, work, photos, priors, cfg, report)
            rec = map_scene(db, photos.root, photos.names, priors, work, cfg, report, cluster_mapper)
            if priors:
                placed = georegister(rec, priors)
                report.stats["georegistered"] = placed is not None
                if placed is not None:
                    report.stats["prior_residual_m"], report.stats["prior_roll_uncertainty_deg"] = placed
                if cfg.prior_sigma > 0 and placed is not None:
                    with report.stage("prior_bundle_adjustment"):
                        report.stats["prior_bundle_adjustment"] = prior_bundle_adjustment(rec, priors,
                                                                                          cfg.prior_sigma)
            report.stats["reconstruction"] = reconstruction_stats(rec)
            registered = set(camera_poses(rec))
            report.stats["unregistered"] = sorted(set(photos.names) - registered)
            report.stats["coverage"] = coverage(view_graph(db, cfg.min_inliers), photos.names, registered)
            report.stats["warnings"] = coverage_warnings(report.stats["coverage"]) + roll_warning(report.stats)
            with report.stage("output"):
                write_scene(Path(cfg.out), work, rec, photos.root, report.as_json(), cfg.undistort)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report.as_json()


def check_config(cfg: SfmConfig) -> None:
    """Reject settings that cannot work, naming the option (the ranges of ``SfmConfig``)."""
    validate(cfg)


def summary_line(report: dict, out: Path) -> str:
    """One line for the command line: what was registered, how long it took, where it went."""
    if "clusters_mapped" in report:
        return f"rank {report['rank']}: mapped {report['clusters_mapped']} clusters for rank 0"
    r = report["reconstruction"]
    skipped = f", {len(report['skipped'])} skipped" if report["skipped"] else ""
    return (f"{report['method']}: registered {r['registered_images']}/{report['photos']} photos{skipped}, "
            f"{r['points']} points, {r['mean_reprojection_error_px']:.2f} px, {report['total_s']:.1f} s "
            f"-> {out}")
