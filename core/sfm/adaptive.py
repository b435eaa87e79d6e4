"""Adaptive divide-and-conquer SfM (after AdaSfM, Chen et al. 2023).

1. Guidance (``--guidance``): GLOMAP's global mapper on a subset spread over the position
   priors gives a coarse global frame, moved into the priors' metric frame; priors stand in
   for images it missed (or for all of them, if it fails). Without priors, by default, no
   guidance: the clusters are chained through their overlaps (``wants_global``).
2. Partition: recursive normalized cuts of the view graph (match weights) into clusters of
   at most ``cluster_size`` images, each grown by ``overlap`` with strongly matched images.
3. Local SfM: COLMAP incremental mapping per cluster, in a process pool.
4. Alignment: each cluster to the global frame by the adaptive Sim3 RANSAC on camera
   centres (and rotations where the guidance has them); clusters the guidance cannot place
   are chained through their overlap with clusters already aligned.
5. Merge: each image takes its pose from the cluster that observes most points through it;
   tracks are unified by retriangulating from the database's matches; images no cluster
   kept are registered into the merged model.
6. Optionally (``--covisible``), the merged model says which images see the same ground but
   were never matched; those pairs are matched and the points retriangulated.
7. A final bundle adjustment under a robust loss refines everything.
"""

from __future__ import annotations

import dataclasses
import enum
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .align import LOOSE_ROLL_DEG, AlignConfig, Sim3, align_sim3, roll_uncertainty_deg
from .clusters import ClusterTask, map_clusters
from .config import Guide, SfmConfig
from .mapping import MapperConfig, incremental_options, largest, map_global
from .matching import view_graph
from .partition import affinity, expand, partition
from .poses import camera_poses, centers, world_from_cam_rotations
from .prior_ba import robust_bundle_adjustment
from .report import Report


@dataclass
class Guidance:
    """The coarse global frame: camera centres (and rotations where known) by image name."""

    centers: dict[str, np.ndarray] = field(default_factory=dict)  # name -> [3]
    rotations: dict[str, np.ndarray] = field(default_factory=dict)  # name -> world_from_cam [3, 3]
    source: str = "none"
    calibrated: bool = False  # the database's cameras hold the global mapper's intrinsics


def _spread(points: np.ndarray) -> float:
    """Median distance of points ``[N, 3]`` to their median: the set's own scale."""
    return float(np.median(np.linalg.norm(points - np.median(points, axis=0), axis=1))) or 1.0


def _align(source: np.ndarray, target: np.ndarray, seed: int, rot_s=None, rot_t=None):
    return align_sim3(source, target, AlignConfig(threshold=0.05 * _spread(target), seed=seed), rot_s, rot_t)


def guidance_from_priors(poses: dict[str, np.ndarray], priors: dict[str, np.ndarray], seed: int) -> Guidance:
    """The global mapper's cameras moved into the priors' frame; priors fill in the rest."""
    names = sorted(n for n in poses if n in priors)
    result = None
    if len(names) >= 3:
        target = np.array([priors[n] for n in names])
        result = _align(centers(poses, names), target, seed)
        if result is not None and roll_uncertainty_deg(target, result) > LOOSE_ROLL_DEG:
            result = None  # priors near a line cannot turn its rotations into their frame
    if result is None:
        return Guidance({n: np.asarray(p) for n, p in priors.items()}, {}, "priors")
    sim, all_names = result.target_from_source, sorted(poses)
    g = Guidance(dict(zip(all_names, sim.apply(centers(poses, all_names)))),
                 dict(zip(all_names, sim.rotation @ world_from_cam_rotations(poses, all_names))),
                 "global-mapper+priors")
    for n, p in priors.items():
        g.centers.setdefault(n, np.asarray(p))
    return g


def seed_intrinsics(db: Path, rec) -> int:
    """Write the cameras that ``rec`` calibrated into the database as known intrinsics.

    Small clusters of a near-planar scene (aerial surveys) cannot fix the focal length
    themselves: from the extraction's guess they converge to twisted models. The global
    mapper calibrates the whole view graph first, so clusters start (and stay) there.
    Returns how many cameras were updated.
    """
    import pycolmap

    database = pycolmap.Database.open(str(db))
    try:
        updated = 0
        for camera in database.read_all_cameras():
            if camera.camera_id in rec.cameras:
                camera.params = rec.cameras[camera.camera_id].params
                camera.has_prior_focal_length = True
                database.update_camera(camera)
                updated += 1
        return updated
    finally:
        database.close()


GUIDANCE_MIN_SHARE = 0.5  # a global mapper's model must hold this share of the images it was given


def wants_global(mode: Guide, priors: dict) -> bool:
    """Whether adaptive runs the global mapper for guidance. ``auto``: only with priors.
    Without them the global mapper has to map every photo (a subset shares too few pairs,
    see ``guidance_subset``) and costs as much as incremental mapping itself (200 shuffled
    aerial photos, 2 cores: 57.5 s against incremental's 21.7 s; 1000: 160 s against 243 s),
    while the clusters chained through their overlaps were as accurate (200: 0.048 deg
    against 0.047; 1000: 0.078 against 0.090) and adaptive's mapping 3.4x / 1.3x faster."""
    return mode is Guide.GLOBAL or (mode is Guide.AUTO and bool(priors))


def guidance_subset(names: list[str], priors: dict, limit: int) -> list[str] | None:
    """At most ``limit`` images spread over the capture for the global mapper (None: all).

    Only with priors on every image: farthest-point sampling of the prior positions (the
    priors already place every camera; the subset only has to calibrate the cameras and
    give rotations everywhere). Without, every image: a subset of photos whose positions are
    unknown shares too few matched pairs to form one model (1000 shuffled aerial photos, 60
    of them: GLOMAP's largest model held 6; all 1000: one model, 0.09 deg, 160 s on 2 cores).
    """
    if limit <= 0 or len(names) <= limit or not all(n in priors for n in names):
        return None
    pts = np.array([priors[n] for n in names], dtype=np.float64)
    chosen, dist = [0], np.linalg.norm(pts - pts[0], axis=1)
    for _ in range(limit - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(pts - pts[chosen[-1]], axis=1))
    return [names[i] for i in sorted(set(chosen))]


def trusted_poses(poses: dict[str, np.ndarray], asked: int) -> dict[str, np.ndarray]:
    """The global mapper's poses as guidance, or none when its largest model holds under
    ``GUIDANCE_MIN_SHARE`` of the ``asked`` images. Without priors a fragment would reject
    every cluster that disagrees with it (1000 shuffled aerial photos: a 6-photo model),
    while without guidance the clusters are chained through their overlaps. With priors a
    fragment cannot be checked either (200 street photos: models of 3-9 photos, focal
    lengths from 137 to 460 px against 201; seeded into the database, they failed every
    cluster), and the priors alone place the clusters."""
    return {} if len(poses) < GUIDANCE_MIN_SHARE * asked else poses


def global_guidance(db: Path, image_dir: Path, work: Path, cfg: MapperConfig, priors: dict,
                    names: list[str]) -> Guidance:
    """Guidance from the global mapper on ``names`` and the priors, when given; its calibrated
    cameras are written into the database for the clusters (``Guidance.calibrated``)."""
    rec = map_global(db, image_dir, work, cfg, names)
    poses = trusted_poses(camera_poses(rec) if rec is not None else {}, len(names))
    calibrated = bool(poses) and seed_intrinsics(db, rec) > 0
    guidance = _guidance(poses, priors, cfg.seed)
    guidance.calibrated = calibrated
    return guidance


def _guidance(poses: dict[str, np.ndarray], priors: dict, seed: int) -> Guidance:
    if priors:
        return guidance_from_priors(poses, priors, seed)
    if not poses:
        return Guidance()
    names = sorted(poses)
    return Guidance(dict(zip(names, centers(poses, names))),
                    dict(zip(names, world_from_cam_rotations(poses, names))), "global-mapper")


def make_clusters(db: Path, cfg: SfmConfig) -> list[list[str]]:
    """Image names of each (overlapping) cluster of the database's view graph."""
    graph = view_graph(db, cfg.min_inliers)
    W = affinity(len(graph.names), graph.pairs, graph.inliers.astype(np.float64))
    groups = expand(W, partition(W, cfg.cluster_size), cfg.overlap)
    return [[graph.names[i] for i in g] for g in groups]


class ClusterStatus(str, enum.Enum):
    """How a cluster's model stood against the guidance."""

    OK = "ok"  # placed by the guidance
    WEAK = "weak"  # too few cameras shared with the guidance (placed through overlaps, if at all)
    REJECTED = "rejected"  # most shared cameras disagree with the guidance, or its focal length
    # disagrees with the other clusters' (``odd_intrinsics``): a broken local model
    FAILED = "failed"  # the cluster's mapping produced no model


class Via(str, enum.Enum):
    """What placed a cluster in the global frame."""

    GUIDANCE = "guidance"
    CHAIN = "chain"  # through its overlap with clusters already placed
    REFERENCE = "reference"  # no guidance at all: the largest cluster defines the frame


@dataclass
class Placed:
    """A cluster's alignment to the global frame."""

    world_from_cluster: Sim3
    via: Via
    inliers: int
    common: int
    threshold: float
    refined: bool = False  # re-estimated from the overlaps with its neighbours

    @property
    def label(self) -> str:
        """For the report: ``guidance``, ``chain+overlap``, ..."""
        return self.via.value + ("+overlap" if self.refined else "")


MIN_COMMON = 4  # cameras shared with the guidance or with placed clusters, to trust an alignment


def align_to_guidance(poses: dict[str, np.ndarray], guidance: Guidance,
                      seed: int) -> tuple[Placed | None, ClusterStatus]:
    """Place a cluster by the guidance: (placement, OK); (None, WEAK) when it shares too few
    cameras with it, or, placed by centres alone, they leave its rotation loose
    (``roll_uncertainty_deg``); (None, REJECTED) when most of them disagree (a broken cluster)."""
    names = sorted(n for n in poses if n in guidance.centers)
    mapped = [n for n in names if n in guidance.rotations]  # placed by the global mapper, not raw priors
    if len(mapped) >= MIN_COMMON:
        names = mapped  # a guidance subset's own cameras are far more precise than GPS priors
    if len(names) < MIN_COMMON:
        return None, ClusterStatus.WEAK
    target = np.array([guidance.centers[n] for n in names])
    use_rot = all(n in guidance.rotations for n in names)
    rot_t = np.array([guidance.rotations[n] for n in names]) if use_rot else None
    rot_s = world_from_cam_rotations(poses, names) if use_rot else None
    result = _align(centers(poses, names), target, seed, rot_s, rot_t)
    if result is None or result.inliers.sum() < max(MIN_COMMON, 0.5 * len(names)):
        return None, ClusterStatus.REJECTED
    if not use_rot and roll_uncertainty_deg(target, result) > LOOSE_ROLL_DEG:
        return None, ClusterStatus.WEAK  # centres near a line (a street): chained instead
    inliers = int(result.inliers.sum())
    return Placed(result.target_from_source, Via.GUIDANCE, inliers, len(names), result.threshold), ClusterStatus.OK


def align_by_chain(poses: dict[str, np.ndarray], placed_poses: dict[str, np.ndarray],
                   seed: int) -> Placed | None:
    """Place a cluster by its overlap with clusters already in the global frame: the cameras
    both hold, centres and rotations (so that shared cameras along a line still fix the roll)."""
    names = sorted(n for n in poses if n in placed_poses)
    if len(names) < MIN_COMMON:
        return None
    result = _align(centers(poses, names), centers(placed_poses, names), seed,
                    world_from_cam_rotations(poses, names), world_from_cam_rotations(placed_poses, names))
    if result is None or result.inliers.sum() < max(MIN_COMMON, 0.5 * len(names)):
        return None
    return Placed(result.target_from_source, Via.CHAIN, int(result.inliers.sum()), len(names), result.threshold)


def transformed_poses(poses: dict[str, np.ndarray], world_from_cluster: Sim3) -> dict[str, np.ndarray]:
    """``cam_from_world [4, 4]`` in the global frame of a cluster's ``cam_from_cluster`` poses."""
    inv = world_from_cluster.inverse()  # cluster_from_world
    out = {}
    for n, T in poses.items():
        R = T[:3, :3] @ inv.rotation
        t = (T[:3, :3] @ inv.translation + T[:3, 3]) / inv.scale
        out[n] = np.vstack([np.hstack([R, t[:, None]]), [0, 0, 0, 1]])
    return out


def place_clusters(cluster_poses: list[dict], guidance: Guidance,
                   seed: int) -> tuple[dict[int, Placed], dict[int, ClusterStatus]]:
    """Alignments of the clusters that can be placed: by the guidance, else (where the guidance
    is weak) chained through overlaps; and the status of every cluster."""
    placed, status = {}, {}
    for k, poses in enumerate(cluster_poses):
        placement, status[k] = align_to_guidance(poses, guidance, seed) if poses else (None, ClusterStatus.FAILED)
        if placement is not None:
            placed[k] = placement
    weak = [k for k, st in status.items() if st is ClusterStatus.WEAK]
    if not placed and weak:  # no guidance at all: the largest cluster defines the frame
        k = max(weak, key=lambda i: len(cluster_poses[i]))
        placed[k] = Placed(Sim3(1.0, np.eye(3), np.zeros(3)), Via.REFERENCE, len(cluster_poses[k]), 0, 0.0)
    progress = True
    while progress:
        progress = False
        world = _world_poses(cluster_poses, placed)
        for k in weak:
            if k not in placed and (p := align_by_chain(cluster_poses[k], world, seed)):
                placed[k], progress = p, True
    return refine_by_overlap(cluster_poses, placed, seed), status


def _world_poses(cluster_poses: list[dict], placed: dict[int, Placed]) -> dict[str, np.ndarray]:
    world = {}
    for k, p in placed.items():
        world.update(transformed_poses(cluster_poses[k], p.world_from_cluster))
    return world


def refine_by_overlap(cluster_poses: list[dict], placed: dict[int, Placed], seed: int) -> dict[int, Placed]:
    """Placements re-estimated from the overlaps, outwards from the largest placed cluster.

    The guidance (noisy priors, a coarse global model) places each cluster roughly; the
    cameras two clusters share agree far better, so neighbours are tied through them. The
    guidance still decides which clusters are kept and fixes the frame of the first one.
    """
    if not placed:
        return placed
    anchor = max(placed, key=lambda k: (placed[k].via is not Via.CHAIN, len(cluster_poses[k])))
    refined, todo = {anchor: placed[anchor]}, set(placed) - {anchor}
    while todo:
        world = _world_poses(cluster_poses, refined)
        best = max(todo, key=lambda k: sum(n in world for n in cluster_poses[k]))
        p = align_by_chain(cluster_poses[best], world, seed)
        refined[best] = placed[best] if p is None else dataclasses.replace(p, via=placed[best].via, refined=True)
        todo.remove(best)
    return refined


def choose_poses(recs: dict[int, object], placed: dict[int, Placed]) -> dict[str, tuple[int, np.ndarray]]:
    """For each image: (cluster, global ``cam_from_world``) from the placed cluster that sees
    most 3D points through it."""
    best: dict[str, tuple[int, int, np.ndarray]] = {}
    for k, p in placed.items():
        rec = recs[k]
        world = transformed_poses(camera_poses(rec), p.world_from_cluster)
        for i in rec.reg_image_ids():
            im = rec.images[i]
            if im.name not in best or im.num_points3D > best[im.name][1]:
                best[im.name] = (k, im.num_points3D, world[im.name])
    return {n: (k, T) for n, (k, _, T) in best.items()}


def guidance_poses(guidance: Guidance, skip) -> dict[str, tuple[int, np.ndarray]]:
    """(-1, ``cam_from_world``) from the guidance for images with a guided pose not in ``skip``:
    the fallback for images that no placed cluster registered."""
    out = {}
    for n, R in guidance.rotations.items():
        if n not in skip:
            T = np.eye(4)
            T[:3, :3] = R.T
            T[:3, 3] = -R.T @ guidance.centers[n]
            out[n] = (-1, T)
    return out


def merge(db: Path, image_dir: Path, recs: dict[int, object], chosen: dict, work: Path):
    """One reconstruction of the chosen poses, triangulated from the database's matches (one
    track per point across clusters); not yet bundle-adjusted (``prior_ba.robust_bundle_adjustment``)."""
    import pycolmap

    database = pycolmap.Database.open(str(db))
    try:
        images = {im.name: im for im in database.read_all_images()}
        db_cameras = {c.camera_id: c for c in database.read_all_cameras()}
    finally:
        database.close()
    by_size = sorted(recs.values(), key=lambda r: -r.num_reg_images())
    rec = pycolmap.Reconstruction()
    for cam_id, cam in db_cameras.items():  # intrinsics of the largest cluster that has the camera
        refined = next((r.cameras[cam_id] for r in by_size if cam_id in r.cameras), cam)
        rec.add_camera_with_trivial_rig(refined)
    for name, (_, T) in sorted(chosen.items(), key=lambda kv: images[kv[0]].image_id):
        im = images[name]
        image = pycolmap.Image(name=name, camera_id=im.camera_id, image_id=im.image_id)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(T[:3, :4]))
    return triangulate(rec, db, image_dir, work)


def triangulate(rec, db: Path, image_dir: Path, work: Path):
    """``rec``'s points rebuilt from all of the database's matches at its (fixed) poses."""
    import pycolmap

    work.mkdir(parents=True, exist_ok=True)
    return pycolmap.triangulate_points(rec, db, image_dir, work, clear_points=True)


def match_covisible(db: Path, names: list[str], rec, work: Path, cfg: SfmConfig) -> dict:
    """Match the pairs whose views ``rec`` says overlap but that were never matched (see
    ``covisible``); statistics for the report."""
    from .covisible import covisible_pairs
    from .matching import match, matched_pairs

    pairs, stats = covisible_pairs(rec, names, matched_pairs(db, names), cfg.covisible, seed=cfg.seed)
    if len(pairs):
        work.mkdir(parents=True, exist_ok=True)
        match(db, names, pairs, work, cfg)
    return stats


def complete(db: Path, image_dir: Path, rec, work: Path, cfg: MapperConfig):
    """``rec`` with the database's remaining images registered into it (COLMAP's mapper
    continuing from an input model); ``rec`` itself if that fails or registers fewer."""
    import pycolmap

    model = work / "input"
    model.mkdir(parents=True, exist_ok=True)
    rec.write_binary(str(model))
    options = incremental_options(dataclasses.replace(cfg, refine_intrinsics=False))
    options.multiple_models = False
    out = largest(pycolmap.incremental_mapping(db, image_dir, work / "mapper", options, input_path=model))
    return out if out is not None and out.num_reg_images() >= rec.num_reg_images() else rec


def per_worker_threads(threads: int, workers: int) -> int:
    """Threads for each of ``workers`` cluster processes sharing ``threads`` (-1: all cores)."""
    if workers <= 1:
        return threads
    total = (os.cpu_count() or 1) if threads < 0 else threads
    return max(1, total // workers)


def map_adaptive(db: Path, image_dir: Path, names: list[str], priors: dict, work: Path, cfg: SfmConfig,
                 report: Report, cluster_mapper=None):
    """AdaSfM on a matched database; the merged pycolmap Reconstruction, or None.
    ``cluster_mapper(tasks)`` maps the clusters (default: a pool of ``cfg.workers`` local
    processes; ``distributed.ClusterGroup.map`` under torchrun)."""
    def map_clusters_(todo, workers):
        if cluster_mapper is not None:  # torchrun's ranks: progress by stage only
            return cluster_mapper(todo)
        return map_clusters(todo, workers, lambda k: report.tick("clusters", k, len(todo)))

    mcfg = MapperConfig(cfg.threads, cfg.min_inliers, cfg.seed)
    with report.stage("guidance"):
        guidance = Guidance()
        if wants_global(cfg.guidance, priors):
            subset = guidance_subset(names, priors, cfg.guidance_max) or names
            guidance = global_guidance(db, image_dir, work / "guidance", mcfg, priors, subset)
    with report.stage("partition"):
        groups = make_clusters(db, cfg)
    local = MapperConfig(per_worker_threads(cfg.threads, cfg.workers), cfg.min_inliers, cfg.seed,
                         refine_intrinsics=not guidance.calibrated)
    tasks = [ClusterTask(k, db, image_dir, g, work / f"cluster_{k}", local) for k, g in enumerate(groups)]
    with report.stage("clusters"):
        results = map_clusters_(tasks, cfg.workers)
    with report.stage("alignment"):
        recs, placed, status = _place(results, guidance, cfg.seed)
    broken = [t for t in tasks if status[t.index] in (ClusterStatus.REJECTED, ClusterStatus.FAILED)]
    fixed = bool(broken) and (guidance.calibrated or consensus_intrinsics(db, recs, status))
    retry = [_retry_task(t, fixed) for t in broken]
    if retry:  # a broken local model: map it once more with another seed (and the others' intrinsics)
        with report.stage("clusters"):
            for r in map_clusters_(retry, cfg.workers):
                results[r.index] = r
        with report.stage("alignment"):
            recs, placed, status = _place(results, guidance, cfg.seed)
    report.stats["adaptive"] = adaptive_stats(guidance, groups, results, placed, status, len(retry))
    chosen = choose_poses(recs, placed)
    fallback = guidance_poses(guidance, chosen)
    report.stats["adaptive"]["images_from_guidance"] = sorted(fallback)
    if len(chosen) + len(fallback) < 2:
        return None
    return merge_and_refine(db, image_dir, names, recs, chosen | fallback, work, cfg, report)


def merge_and_refine(db: Path, image_dir: Path, names: list[str], recs: dict[int, object], chosen: dict,
                     work: Path, cfg: SfmConfig, report: Report):
    """Steps 5-7: the merged model of the ``chosen`` poses, completed, optionally with
    co-visible pairs matched, then robustly bundle-adjusted."""
    with report.stage("merge"):
        rec = merge(db, image_dir, recs, chosen, work / "merged")
    mcfg = MapperConfig(cfg.threads, cfg.min_inliers, cfg.seed)
    missing = sorted(set(names) - set(camera_poses(rec)))
    report.stats["adaptive"]["missing_after_merge"] = missing
    if missing:  # lost by their cluster and not in the guidance: registered into the merged model
        with report.stage("completion"):
            rec = complete(db, image_dir, rec, work / "completion", mcfg)
    new_pairs = 0
    if cfg.covisible > 0:
        with report.stage("covisible"):
            stats = match_covisible(db, names, rec, work / "covisible", cfg)
        report.stats["adaptive"]["covisible"], new_pairs = stats, stats["proposed"]
    with report.stage("final_bundle_adjustment"):
        if missing or new_pairs:  # tracks from the completed poses and the new matches
            rec = triangulate(rec, db, image_dir, work / "final")
        robust_bundle_adjustment(rec)
    return rec


def _retry_task(task: ClusterTask, fixed_intrinsics: bool) -> ClusterTask:
    """The same cluster mapped again, with another seed, into another folder; with
    ``fixed_intrinsics``, keeping the database's intrinsics instead of refining its own."""
    mapper = dataclasses.replace(task.mapper, seed=task.mapper.seed + 1,
                                 refine_intrinsics=task.mapper.refine_intrinsics and not fixed_intrinsics)
    return dataclasses.replace(task, out=task.out.with_name(task.out.name + "_retry"), mapper=mapper)


def _place(results: list, guidance: Guidance, seed: int):
    """(reconstructions, placements, statuses) of the cluster results."""
    import pycolmap

    recs = {r.index: pycolmap.Reconstruction(str(r.model)) for r in results if r.model is not None}
    odd = odd_intrinsics(recs)
    cluster_poses = [camera_poses(recs[k]) if k in recs and k not in odd else {} for k in range(len(results))]
    placed, status = place_clusters(cluster_poses, guidance, seed)
    status.update({k: ClusterStatus.REJECTED for k in odd})
    return recs, placed, status


FOCAL_TOLERANCE = 0.1  # relative distance of a cluster's focal length from the clusters' median


def odd_intrinsics(recs: dict[int, object]) -> set[int]:
    """Clusters whose focal length for a camera that at least two other clusters estimated
    too is over ``FOCAL_TOLERANCE`` away from their median: self-calibration gone wrong (in
    nadir views of nearly flat ground focal length and distance trade off; 200 shuffled
    aerial photos, no guidance: one cluster of eight at 1413 px against 201, its rotations
    then off by degrees). Without guidance no other check would catch it."""
    focal: dict[int, dict[int, float]] = {}  # camera_id -> {cluster: focal length, pixels}
    for k, rec in recs.items():
        for camera_id, camera in rec.cameras.items():
            focal.setdefault(camera_id, {})[k] = float(camera.mean_focal_length())
    odd = set()
    for per_cluster in focal.values():
        if len(per_cluster) >= 3:
            median = float(np.median(list(per_cluster.values())))
            odd |= {k for k, f in per_cluster.items() if abs(f - median) > FOCAL_TOLERANCE * median}
    return odd


def consensus_intrinsics(db: Path, recs: dict[int, object], status: dict[int, ClusterStatus]) -> bool:
    """Write the intrinsics of the largest cluster not broken into the database, for the
    retried clusters to keep; False when every cluster is broken."""
    good = [k for k in recs if status[k] not in (ClusterStatus.REJECTED, ClusterStatus.FAILED)]
    if not good:
        return False
    return seed_intrinsics(db, recs[max(good, key=lambda k: recs[k].num_reg_images())]) > 0


def adaptive_stats(guidance: Guidance, groups: list, results: list, placed: dict[int, Placed],
                   status: dict[int, ClusterStatus], retried: int) -> dict:
    """Per-cluster sizes, registrations and alignments, for report.json."""
    clusters = []
    for k, (g, r) in enumerate(zip(groups, results)):
        p = placed.get(k)
        clusters.append({"images": len(g), "registered": r.registered, "rank": r.rank,
                         "guidance": status[k].value, "aligned_by": p.label if p else None,
                         "align_inliers": p.inliers if p else 0, "align_common": p.common if p else 0,
                         "align_threshold": p.threshold if p else None})
    return {"guidance": guidance.source, "guidance_images": len(guidance.centers), "retried": retried,
            "intrinsics_from_guidance": guidance.calibrated,
            "clusters": clusters}
