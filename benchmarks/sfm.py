"""Structure-from-motion backends on scenes with ground truth: time, registration, accuracy.

    .venv/bin/python -m benchmarks.sfm [--datasets herz,aerial]
        [--methods incremental,global,hierarchical,adaptive[,adaptive+covisible4]]

Datasets:
- ``herz``: Strecha's Herz-Jesus-P8 (8 photos, 3072x2048, ../shared/data/strecha), downscaled
  to ``--herz-size`` pixels; truth from ``gt_dense_cameras``.
- ``aerial-shuffled``: the same photos under shuffled names and without priors (#15: pairs
  from retrieval, no GPS).
- ``aerial``: a datagen town seen from the air (``--aerial-images`` >= 200 photos at
  ``--aerial-resolution``, noisy GPS priors with ``--gps-sigma`` m, ``--aerial-blocks``), rendered
  into ``--out``/aerial_N_RESpx_gpsSIGMA if absent (about 1.7 s per 256-pixel photo on 2 cores).
- ``street``: the same town from a drive at eye height (views ahead, 40 deg left, 40 deg right
  in turn), with the same options; ``street-shuffled`` as ``aerial-shuffled``.

For each dataset, features and matches are computed once (priors, where the dataset has
them, choose and filter the pairs), then every method maps the same database. Where the
chosen pairs are not all pairs, the baseline ``incremental-exhaustive`` (COLMAP's usual
recipe: every pair matched, no priors, then incremental mapping; once per photo set, or
estimated from ``--exhaustive-sample`` random pairs) gets its own database, and the
speed-up of ``adaptive`` end to end over it is printed. Printed per method: total time (extraction + matching + mapping), registered photos, median rotation
error (degrees) and median camera-centre error after Sim3 alignment to the truth (in the
truth's units; metres for both datasets). ``adaptive+covisibleK`` is adaptive with
``--covisible K``. Each method maps its own copy of the database. Results also go to
``--out``/results.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.sfm.config import Priors

ROOT = Path(__file__).resolve().parents[1]
HERZ = ROOT.parent / "shared" / "data" / "strecha" / "Herz-Jesus-P8"
METHODS = ("incremental", "global", "hierarchical", "adaptive")
RECALL_K = 20  # retrieval recall is measured at 20 neighbours


@dataclass
class Dataset:
    name: str
    images: Path
    truth: dict  # name -> cam_from_world [4, 4]
    priors: Priors  # none, or the datagen priors file
    scene: Path | None = None  # datagen folder (cameras, depth/): retrieval recall is measured


def herz(out: Path, size: int) -> Dataset:
    from benchmarks.datasets import downscale_photos, read_strecha_poses

    images = out / f"herz_{size}"
    downscale_photos(HERZ / "images", images, size)
    return Dataset("herz", images, read_strecha_poses(HERZ / "gt_dense_cameras"), Priors())


def town(out: Path, layout: str, n: int, resolution: int, gps_sigma: float, blocks: int = 3) -> Dataset:
    """A datagen town of ``blocks`` x ``blocks`` city blocks seen along ``layout`` (aerial: a
    survey flight over it all, so more blocks keep the photo density of a larger set near that
    of a smaller one; street: a drive along every east-west street)."""
    from core.io.transforms import read_transforms

    grid = "" if blocks == 3 else f"_{blocks}blocks"
    folder = out / f"{layout}_{n}_{resolution}px_gps{gps_sigma:g}{grid}"
    if not (folder / "transforms.json").is_file():
        cmd = [sys.executable, "-m", "datagen", "scene", "--layout", layout, "--out", str(folder),
               "--images", str(n), "--resolution", str(resolution), "--gps-sigma", str(gps_sigma),
               "--blocks", str(blocks), "--samples", "16", "--seed", "0"]
        print("rendering:", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
    truth = {f.name: f.camera.cam_from_world for f in read_transforms(folder / "transforms.json")}
    return Dataset(layout, folder / "images", truth, Priors(file=folder / "priors.json"), folder)


def shuffled(ds: Dataset, out: Path, seed: int = 0) -> Dataset:
    """``ds`` as a careless capture: file names shuffled, no priors (JPEG EXIF GPS is not
    read without ``--priors exif``), the photos linked, not copied."""
    names = sorted(p.name for p in ds.images.iterdir())
    order = np.random.default_rng(seed).permutation(len(names))
    images = out / f"{ds.name}_shuffled" / "images"
    images.mkdir(parents=True, exist_ok=True)
    truth = {}
    for k, name in zip(order, names):
        new = f"photo_{k:04d}{Path(name).suffix}"
        if not (images / new).exists():
            (images / new).symlink_to((ds.images / name).resolve())
        truth[new] = ds.truth[name]
    return Dataset(f"{ds.name}-shuffled-nogps", images, truth, Priors(), ds.scene)


def prepare(ds: Dataset, work: Path, args, exhaustive: bool = False):
    """Features and verified matches of a dataset: (database, config, photos, priors, seconds).
    ``exhaustive``: every pair, whatever the priors say."""
    from core.sfm.config import SfmConfig
    from core.sfm.inputs import find_photos
    from core.sfm.pipeline import features_and_matches
    from core.sfm.priors import read_priors
    from core.sfm.report import Report

    cfg = SfmConfig(images=ds.images, out=work / "unused", priors=ds.priors, threads=args.threads,
                    workers=args.workers, cluster_size=args.cluster_size)
    if exhaustive:
        cfg.exhaustive_max = 10**9
    photos = find_photos(ds.images)
    priors = read_priors(ds.priors, photos.root, photos.names)
    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    if db.exists():
        db.unlink()
    report = Report()
    features_and_matches(db, work, photos, priors, cfg, report)
    seconds = report.timings["extraction"] + report.timings["pairs"] + report.timings["matching"]
    return db, cfg, photos, priors, seconds, report.stats["pairs"]


def map_method(method: str, db: Path, cfg, photos, priors, work: Path, report=None):
    """The method's reconstruction of a copy of the prepared database (adaptive writes into its
    database: calibrated cameras, co-visible matches; the next method must not see them);
    ``report`` (a ``core.sfm.report.Report``) receives its stage timings and statistics."""
    import dataclasses
    import shutil

    from core.sfm.config import Method
    from core.sfm.logs import colmap_logs
    from core.sfm.pipeline import map_scene
    from core.sfm.report import Report

    base, _, covisible = method.partition("+covisible")  # "adaptive+covisible4": --covisible 4
    cfg = dataclasses.replace(cfg, method=Method(base), covisible=int(covisible or 0))
    work.mkdir(parents=True, exist_ok=True)
    shutil.copy(db, work / "database.db")
    db = work / "database.db"
    with colmap_logs(work / "logs"):  # cluster workers log too: into the method's folder
        return map_scene(db, photos.root, photos.names, priors, work, cfg, report or Report())


def evaluate(rec, truth: dict) -> dict:
    from core.sfm.poses import camera_poses, compare_poses

    if rec is None:
        return {"registered": 0, "rotation_deg": None, "center": None}
    e = compare_poses(camera_poses(rec), truth)
    finite = e["registered"] >= 3
    return {"registered": e["registered"],
            "rotation_deg": float(np.median(e["rotation_deg"])) if finite else None,
            "center": float(np.median(e["center"])) if finite else None}


def run(ds: Dataset, methods: list[str], out: Path, args) -> list[dict]:
    """Every method on the dataset's chosen pairs; then, for sets above ``--exhaustive-max``,
    the baseline (computed once per photo set and kept in ``out``, shared by its shuffled copy)."""
    import pycolmap

    pycolmap.logging.minloglevel = 2
    work = out / f"work_{ds.name}"
    db, cfg, photos, priors, prep_s, pairs = prepare(ds, work, args)
    print(f"{ds.name}: {pairs['matched']} pairs matched ({pairs['strategy']}), "
          f"{pairs['matched'] / max(1, pairs['exhaustive_count']):.1%} of all {pairs['exhaustive_count']}", flush=True)
    if ds.scene is not None and cfg.retrieval > 0 and len(photos.names) > cfg.exhaustive_max:
        print(f"{ds.name}: {retrieval_quality(ds, db, photos.names, cfg)}", flush=True)
    rows = [_run_method(ds, method, db, cfg, photos, priors, (prep_s, pairs), work / method) for method in methods]
    cached = baseline_file(ds, out, args)
    if len(photos.names) > cfg.exhaustive_max and ("incremental" in methods or cached.is_file()):
        if not cached.is_file():  # the same photos under other names (shuffled) share it
            base = exhaustive_baseline(ds, out, args, rows[methods.index("incremental")])
            cached.write_text(json.dumps(base, indent=2))
        base = json.loads(cached.read_text()) | {"dataset": ds.name}
        rows.append(base)
        for r in rows[:-1]:
            if r["registered"]:
                print(f"{ds.name}: {r['method']} end to end {base['total_s'] / r['total_s']:.2f}x faster than "
                      f"{base['method']} ({r['total_s']:.1f} s vs {base['total_s']:.1f} s), "
                      f"{r['pairs']} pairs vs {base['pairs']} ({r['pairs'] / base['pairs']:.1%}), median rotation "
                      f"error {_deg(r)} vs {_deg(base)}", flush=True)
    return rows


def retrieval_quality(ds: Dataset, db: Path, names: list[str], cfg) -> str:
    """Recall at k = 20 (#15's protocol; the pairs use ``--retrieval``) of the retrieved photos
    against those that truly share 30 % / 50 % of the view (from datagen's cameras and depth;
    shuffled names resolved)."""
    from benchmarks.datasets import retrieval_recall, view_overlap
    from core.io.transforms import read_transforms
    from core.sfm.retrieval import retrieval_pairs
    from datagen.outputs import read_depth

    start = time.perf_counter()
    pairs = retrieval_pairs(db, names, RECALL_K, cfg.seed)
    seconds = time.perf_counter() - start
    cams = {f.image_path.name: f.camera for f in read_transforms(ds.scene / "transforms.json")}
    files = [(ds.images / n).resolve().name for n in names]
    depths = np.array([read_depth(ds.scene / "depth" / f"{Path(f).stem}.exr") for f in files])
    overlap = view_overlap([cams[f] for f in files], depths)
    recall = [retrieval_recall(pairs, overlap, RECALL_K, t) for t in (0.3, 0.5)]
    return (f"retrieval recall at {RECALL_K} of the photos sharing >= 30 % / 50 % of the view: "
            f"{recall[0]:.3f} / {recall[1]:.3f} ({seconds:.1f} s for retrieval)")


def baseline_file(ds: Dataset, out: Path, args) -> Path:
    """Where the exhaustive baseline of the dataset's photos is kept: named after the folder of
    the real photos (shuffled copies link to them), so a later run reuses it."""
    real = next(iter(sorted(ds.images.iterdir()))).resolve().parent.parent.name
    sample = f"_sample{args.exhaustive_sample}" if args.exhaustive_sample > 0 else ""
    return out / f"baseline_{real}{sample}.json"


def exhaustive_baseline(ds: Dataset, out: Path, args, incremental: dict) -> dict:
    """COLMAP's usual recipe on the dataset's photos: every pair matched (no priors: none
    filter the pairs), then one incremental model. With ``--exhaustive-sample S`` only S
    random pairs are matched and the matching time is scaled to all pairs; the mapping time is
    then ``incremental``'s on the chosen pairs, an underestimate (matching every pair only
    adds verified pairs and track observations to map), and the accuracy is not measured."""
    plain = Dataset(ds.name, ds.images, ds.truth, Priors())
    work = out / f"work_{ds.name}_exhaustive"
    if args.exhaustive_sample <= 0:
        db, cfg, photos, _, prep_s, pairs = prepare(plain, work, args, exhaustive=True)
        return _run_method(ds, "incremental", db, cfg, photos, {}, (prep_s, pairs), work / "incremental",
                           label="incremental-exhaustive")
    extraction_s, matching_s, sampled, total = sampled_matching(plain, work, args)
    row = {"dataset": ds.name, "method": "incremental-exhaustive (estimated)", "photos": incremental["photos"],
           "features_matching_s": extraction_s + matching_s * total / sampled,
           "mapping_s": incremental["mapping_s"], "pairs": total, "registered": None,
           "rotation_deg": None, "center": None,
           "error": None, "estimate": {"sampled_pairs": sampled, "sampled_matching_s": matching_s,
                                       "extraction_s": extraction_s, "mapping": "incremental on the chosen pairs"}}
    row["total_s"] = row["features_matching_s"] + row["mapping_s"]
    print(f"{ds.name}: exhaustive matching estimated from {sampled} random pairs of {total} "
          f"({matching_s:.1f} s: {1000 * matching_s / sampled:.2f} ms a pair); mapping time taken from "
          f"incremental on the chosen pairs (a lower bound)", flush=True)
    print(_format(row), flush=True)
    return row


def sampled_matching(ds: Dataset, work: Path, args) -> tuple[float, float, int, int]:
    """Features of every photo and ``--exhaustive-sample`` random pairs of all matched and
    verified: (extraction s, matching s, sampled pairs, all pairs)."""
    from core.sfm.config import SfmConfig
    from core.sfm.inputs import find_photos
    from core.sfm.matching import extract, match
    from core.sfm.pairs import exhaustive_pairs

    cfg = SfmConfig(images=ds.images, out=work / "unused", threads=args.threads)
    photos = find_photos(ds.images)
    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    if db.exists():
        db.unlink()
    start = time.perf_counter()
    extract(db, photos, cfg)
    extraction_s = time.perf_counter() - start
    every = exhaustive_pairs(len(photos.names))
    pick = np.random.default_rng(0).choice(len(every), min(args.exhaustive_sample, len(every)), replace=False)
    start = time.perf_counter()
    match(db, photos.names, every[np.sort(pick)], work, cfg)
    return extraction_s, time.perf_counter() - start, len(pick), len(every)


def _deg(row: dict) -> str:
    return "-" if row["rotation_deg"] is None else f"{row['rotation_deg']:.3f} deg"


def _run_method(ds, method, db, cfg, photos, priors, prepared: tuple[float, dict], work: Path,
                label: str | None = None) -> dict:
    from core.sfm.report import Report

    prep_s, pairs = prepared
    report = Report()
    start = time.perf_counter()
    try:
        rec = map_method(method, db, cfg, photos, priors, work, report)
        error = None
    except Exception as e:  # a backend failing is a result, not a crash of the benchmark
        rec, error = None, str(e)
    mapping_s = time.perf_counter() - start
    row = {"dataset": ds.name, "method": label or method, "photos": len(photos.names),
           "features_matching_s": prep_s, "mapping_s": mapping_s, "total_s": prep_s + mapping_s,
           "pairs": pairs["matched"],
           **evaluate(rec, ds.truth), "error": error,
           "stages_s": {k: round(v, 1) for k, v in report.timings.items()}}
    if "adaptive" in report.stats:
        row["adaptive"] = adaptive_summary(report.stats)
    print(_format(row), flush=True)
    if "adaptive" in row:
        print(f"  {row['adaptive']}; stages (s) {row['stages_s']}", flush=True)
    return row


def adaptive_summary(stats: dict) -> str:
    """Which path adaptive took and how its clusters were placed, in one line."""
    a = stats["adaptive"]
    clusters = a["clusters"]
    placed = Counter(c["aligned_by"] or "not placed" for c in clusters)
    broken = sum(c["guidance"] in ("rejected", "failed") for c in clusters)
    return (f"adaptive: {stats.get('adaptive_path', 'clusters')}, guidance {a['guidance']}, {len(clusters)} clusters ("
            + ", ".join(f"{n} {how}" for how, n in placed.most_common())
            + f"), {broken} rejected or failed after {a['retried']} retried, "
            f"{len(a.get('images_from_guidance', []))} photos from the guidance, {len(a.get('missing_after_merge', []))} completed")


def _format(r: dict) -> str:
    rot = "-" if r["rotation_deg"] is None else f"{r['rotation_deg']:.3f}"
    ctr = "-" if r["center"] is None else f"{r['center']:.4f}"
    return (f"{r['dataset']:7s} {r['method']:22s} total {r['total_s']:7.1f} s (features+matching "
            f"{r['features_matching_s']:.1f} s, mapping {r['mapping_s']:.1f} s)  registered "
            f"{'-' if r['registered'] is None else r['registered']}/{r['photos']} (largest model)  {r['pairs']} pairs  median rotation error {rot} deg  "
            f"median centre error {ctr}"
            + (f"  [{r['error']}]" if r["error"] else ""))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--datasets", default="herz,aerial",
                   help="comma-separated: herz, aerial, street, and aerial-shuffled, street-shuffled "
                        "(names shuffled, no GPS)")
    p.add_argument("--methods", default=",".join(METHODS),
                   help="comma-separated: " + ", ".join(METHODS) + ", adaptive+covisibleK")
    p.add_argument("--out", type=Path, default=ROOT / "out" / "bench_sfm")
    p.add_argument("--herz-size", type=int, default=1024, help="larger side of the downscaled photos")
    p.add_argument("--aerial-images", type=int, default=300, help="photos of the aerial (or street) set (>= 200)")
    p.add_argument("--aerial-resolution", type=int, default=256)
    p.add_argument("--aerial-blocks", type=int, default=3, help="the aerial town is a grid of N x N city blocks")
    p.add_argument("--gps-sigma", type=float, default=3.0)
    p.add_argument("--threads", type=int, default=-1)
    p.add_argument("--workers", type=int, default=2, help="adaptive/hierarchical cluster workers")
    p.add_argument("--cluster-size", type=int, default=40)
    p.add_argument("--exhaustive-sample", type=int, default=0,
                   help="estimate the exhaustive baseline from this many random pairs (0: match them all)")
    args = p.parse_args()
    methods = args.methods.split(",")
    rows = []
    for name in args.datasets.split(","):
        layout = name.removesuffix("-shuffled")
        ds = herz(args.out, args.herz_size) if name == "herz" else town(
            args.out, layout, args.aerial_images, args.aerial_resolution, args.gps_sigma, args.aerial_blocks)
        if name.endswith("-shuffled"):
            ds = shuffled(ds, args.out)
        rows += run(ds, methods, args.out, args)
    (args.out / "results.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
