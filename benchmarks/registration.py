"""Registration of Gaussian fields trained in different frames.

    .venv/bin/python -m benchmarks.registration [--steps 3000] [--downscale 8]

Case ``lego`` (the real case of the issue): lego's views, every 8th held out, the rest
split in two by 2-means on the camera centres; each half is trained by Tessera in its own
randomly moved frame (a uniform random rotation, a translation up to the object's size),
then half 0 (source) is registered to half 1 (target). Printed: rotation error (geodesic,
°), translation error (% of the object's box diagonal, at the object's centre and at the
source frame's origin: see ``translation_errors``), the time of sampling +
registration, and the held-out PSNR on all held-out views of each half, of the merged
field (source moved by the estimate, joined with the target) and of one field trained on
all training views at once — same steps, same settings, same process.
Needs ../shared/data/lego beside the checkout.

Case ``lego_scale``: the lego halves as bare PLY files (no cameras, so no cleaning by
them), rigid and with half 0 scaled by 1.7 (registered with ``--scale``).

Case ``pairs`` (``--pairs N``, ``--methods recipe,fpfh,learned``): N datagen objects of categories held out of
any training (every 4th category), rendered small (``--pair-resolution`` px, ``--pair-views`` views)
into ``OUT/corpus`` unless already there; each of an object's two registration blocks is
trained by Tessera in its own perturbed frame from the block's sparse points (datagen's
surface samples, standing in for what SfM gives a real capture: from random points, a
1000-step field of these small renders is too rough for any registration),
then block 1 (source) is registered to block 0 (target) by each method (``recipe``: the plain
FPFH + RANSAC + ICP of Open3D's tutorial, ``recipe_pose``; trained blocks are
kept under OUT/pairs and reused by later runs). Printed per method: rotation error (mean,
median, 90th percentile), translation error as % of the object's box diagonal (at its centre), success
at (5°, 5 %) and (10°, 10 %), seconds per pair (sampling + registration) and the same
split by overlap (the fraction of the source's surface points within 2 voxels of the
target's under the true transform). A failed registration counts as a failure.
``--pair-gap-deg G`` makes the pairs partial: each object leaves out the views in a band
between its blocks, of a width drawn in [0, G] degrees (``OUT/corpus_gapG``, ``OUT/pairs_gapG``).
``--pair-seen-points``: each block starts from the surface samples its own views see (in
front of the rendered depth in two of them), not every sample of the object: a block's
field then holds nothing of what its views miss, as a block reconstructed by SfM alone
(``_seen`` folders). Each pair also prints the surface the two blocks see in common (the
fraction of the source block's points the target block holds too), and the summary is split
by it. ``--pair-clean-renders``: 32 samples, denoised, instead of 8 noisy ones (``_clean``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np

from core.io.ply import read_ply, write_ply
from core.io.scene import read_scene
from core.register.corpus import pair_truth, trained_pair
from core.register.merge import merge
from core.io.transforms import write_transforms
from core.register.pipeline import RegisterConfig, register
from core.register.rigid import apply, rotation_error_deg, translation_error
from core.splat.data import split_train_test
from core.splat.evaluate import EvalConfig, evaluate_file
from core.splat.strategy import DensifyConfig
from core.splat.trainer import TrainConfig, train
from datagen.categories import held_out_categories
from datagen.pairs import kmeans, random_rigid

ROOT = Path(__file__).resolve().parents[1]


def moved(frames, world_from_block: np.ndarray, split: str):
    """``frames`` with their cameras in a block frame: cam_from_block = cam_from_world @ world_from_block."""
    return [dataclasses.replace(f, split=split, camera=dataclasses.replace(
        f.camera, cam_from_world=f.camera.cam_from_world @ world_from_block)) for f in frames]


def half_scenes(data: Path, out: Path, seed: int) -> tuple[list[Path], list[np.ndarray], Path]:
    """Two half scenes in random frames (each with all held-out views as its test split),
    their ``world_from_block``, and the whole scene (all training views, world frame)."""
    rng = np.random.default_rng(seed)
    scene = read_scene(data, load_points=False)
    train_frames, test_frames = split_train_test(scene, 8)
    centres = np.array([f.camera.center for f in train_frames])
    labels = kmeans(centres, 2, rng)
    size = float(np.linalg.norm(centres.max(0) - centres.min(0)))
    folders, transforms = [], []
    for b in range(2):
        T = random_rigid(rng, math.pi, 0.5 * size)
        half = [f for f, lab in zip(train_frames, labels) if lab == b]
        folder = out / f"half{b}_scene"
        folder.mkdir(parents=True, exist_ok=True)
        write_transforms(folder / "transforms.json", moved(half, T, "train") + moved(test_frames, T, "test"))
        folders.append(folder)
        transforms.append(T)
    whole = out / "whole_scene"
    whole.mkdir(parents=True, exist_ok=True)
    write_transforms(whole / "transforms.json", moved(train_frames, np.eye(4), "train")
                     + moved(test_frames, np.eye(4), "test"))
    return folders, transforms, whole


def train_field(scene: Path, out: Path, args, steps: int | None = None, init: Path | None = None,
                downscale: float | None = None) -> tuple[Path, float]:
    steps = steps or args.steps
    densify = (DensifyConfig(refine_start=min(500, steps // 6), refine_stop=int(0.6 * steps), reset_every=3000)
               if init is None else
               DensifyConfig(refine_start=10 ** 9, refine_stop=0, reset_every=10 ** 9))  # fine-tune: no growth
    cfg = TrainConfig(scene=scene, out=out, steps=steps, downscale=downscale or args.downscale, background="white",
                      random_background=args.random_background, init_points=args.init_points,
                      checkpoint_every=10 ** 9, init=init, densify=densify)
    t0 = time.perf_counter()
    train(cfg)
    return out / "gaussians.ply", time.perf_counter() - t0


def psnr(scene: Path, ply: Path, args, name: str) -> float:
    rep = evaluate_file(EvalConfig(scene=scene, gaussians=ply, downscale=args.downscale, background="white",
                                   out=args.out / "eval" / name))
    return float(rep["psnr"])


def lego(args) -> dict:
    out = args.out / "lego"
    if out.exists():
        shutil.rmtree(out)  # a fresh run: every time printed is measured now
    scenes, world_from_block, whole = half_scenes(args.data, out, args.seed)
    fields = [train_field(s, out / f"half{b}", args) for b, s in enumerate(scenes)]
    full, full_s = train_field(whole, out / "whole", args)
    t0 = time.perf_counter()
    reg = register(RegisterConfig(source=out / "half0", target=out / "half1", out=out / "registered", apply=True,
                                  turns=not args.no_turns))
    secs = time.perf_counter() - t0
    reg_dir = out / "registered"
    write_ply(reg_dir / "union.ply", merge([read_ply(fields[1][0]), read_ply(reg_dir / "source_in_target.ply")]))
    tuned, tune_s = train_field(reg_dir / "scene", out / "finetuned", args, args.finetune_steps,
                                reg_dir / "merged.ply")
    truth = np.linalg.inv(world_from_block[1]) @ world_from_block[0]
    diag, centre = object_box(full, world_from_block[0])
    est = reg.target_from_source
    row = dict(rotation_deg=rotation_error_deg(est, truth), **translation_errors(est, truth, centre, diag),
               seconds=secs, seconds_parts=reg.seconds, overlap=reg.overlap, fitness=reg.fitness,
               train_s=[fields[0][1], fields[1][1], full_s],
               psnr_half0=psnr(scenes[0], fields[0][0], args, "half0"),
               psnr_half1=psnr(scenes[1], fields[1][0], args, "half1"),
               psnr_union=psnr(scenes[1], reg_dir / "union.ply", args, "union"),
               psnr_merged=psnr(scenes[1], reg_dir / "merged.ply", args, "merged"),
               psnr_finetuned=psnr(scenes[1], tuned, args, "finetuned"), finetune_s=tune_s,
               psnr_whole=psnr(whole, full, args, "whole"))
    print(f"lego halves: rotation error {row['rotation_deg']:.3f}°, translation {row['translation_pct']:.3f} % "
          f"of the diagonal at the object's centre ({row['translation_origin_pct']:.3f} % at the source frame's "
          f"origin), {secs:.1f} s (sampling + registration {reg.seconds['sample'] + reg.seconds['register']:.1f} s, "
          f"photos' check {reg.seconds.get('turns', 0):.1f} s, "
          f"with reading and cleaning {sum(reg.seconds.values()):.1f} s), "
          f"overlap {reg.overlap:.2f}, carved {reg_carved(reg_dir)}\n  held-out PSNR: half 0 {row['psnr_half0']:.2f} dB, half 1 "
          f"{row['psnr_half1']:.2f} dB; merged: plain union {row['psnr_union']:.2f} dB, carved "
          f"{row['psnr_merged']:.2f} dB, + {args.finetune_steps} fine-tuning steps on both halves' photos "
          f"{row['psnr_finetuned']:.2f} dB ({tune_s:.0f} s); all views at once ({args.steps} steps, "
          f"{full_s:.0f} s) {row['psnr_whole']:.2f} dB", flush=True)
    return row


def object_box(whole: Path, world_from_source: np.ndarray) -> tuple[float, np.ndarray]:
    """Lego's robust box (1st-99th percentile of the opaque means of ``whole``, the field
    trained in the world frame): its diagonal and its centre ``[3]`` in the source frame."""
    lo, hi = np.percentile(read_points(whole), [1, 99], axis=0)
    return float(np.linalg.norm(hi - lo)), apply(np.linalg.inv(world_from_source), (lo + hi)[None] / 2)[0]


def translation_errors(est: np.ndarray, truth: np.ndarray, centre: np.ndarray, diag: float) -> dict:
    """Translation error in % of the object's diagonal, at the object's centre ``[3]``
    (source frame), and at the source frame's origin. The frames are moved at random, so
    their origin can lie far from the object, where a rotation error alone moves the
    origin by angle × distance: the origin figure mixes rotation into translation, the
    centre figure is the object's own shift (DReg-NeRF's objects sit at the origin)."""
    return dict(translation_pct=100 * translation_error(est, truth, centre[None]) / diag,
                translation_origin_pct=100 * translation_error(est, truth) / diag)


def reg_carved(reg_dir: Path) -> dict:
    return json.loads((reg_dir / "registration.json").read_text()).get("carved")


def lego_scale(args) -> dict:
    """Half 0 moved by a similarity (scale 1.7, as two SfM runs of one site differ) and
    registered with ``--scale`` to half 1, as bare PLY files (no cameras to clean with);
    the same pair without the scale as the reference. Needs the lego case's halves."""
    from core.register.rigid import make_transform, scale_of
    from core.gaussians import rotation_from_quat

    out = args.out / "lego"
    if not (out / "half1" / "gaussians.ply").is_file():
        lego(args)
    world_from_block = half_scenes(args.data, args.out / "lego_truth", args.seed)[1]
    truth = np.linalg.inv(world_from_block[1]) @ world_from_block[0]
    S = make_transform(rotation_from_quat([0.3, 0.1, -0.8, 0.4]), [0.5, 1.0, -0.2], 1.7)  # scaled_from_half0
    write_ply(args.out / "half0_scaled.ply", read_ply(out / "half0" / "gaussians.ply").transformed(S))
    diag, centre = object_box(out / "whole" / "gaussians.ply", world_from_block[0])
    rows = {}
    for name, src, T, c, scale in (("rigid", out / "half0" / "gaussians.ply", truth, centre, False),
                                   ("similarity", args.out / "half0_scaled.ply", truth @ np.linalg.inv(S),
                                    apply(S, centre[None])[0], True)):
        t0 = time.perf_counter()
        est = register(RegisterConfig(source=src, target=out / "half1" / "gaussians.ply", scale=scale)).target_from_source
        rows[name] = dict(rotation_deg=rotation_error_deg(est, T), scale_error_pct=100 * abs(scale_of(est) / scale_of(T) - 1),
                          **translation_errors(est, T, c, diag), seconds=time.perf_counter() - t0)
        r = rows[name]
        print(f"lego halves as bare PLYs, {name}: rotation {r['rotation_deg']:.3f}°, scale error "
              f"{r['scale_error_pct']:.2f} %, translation {r['translation_pct']:.2f} % of the diagonal at the object's "
              f"centre ({r['translation_origin_pct']:.2f} % at the origin), "
              f"{r['seconds']:.1f} s", flush=True)
    return rows


def read_points(ply: Path) -> np.ndarray:
    from core.io.ply import read_ply

    g = read_ply(ply)
    return g.means[g.opacities > 0.5]


def render_corpus(folder: Path, args) -> list[Path]:
    """The benchmark's objects (rendered by datagen when missing)."""
    import subprocess
    import sys

    if not (folder / "manifest.json").is_file() or len(list((folder / "objects").glob("*/item.json"))) < args.pairs:
        subprocess.run([sys.executable, "-m", "datagen", "objects", "--out", str(folder), "--count", str(args.pairs),
                        "--views", str(args.pair_views), "--resolution", str(args.pair_resolution),
                        "--samples", "32" if args.pair_clean_renders else "8",
                        "--denoise" if args.pair_clean_renders else "--no-denoise", "--seed", "1000", "--test-fraction", "1.0",
                        "--val-fraction", "0", "--categories", ",".join(held_out_categories()),
                        "--max-block-gap-deg", str(args.pair_gap_deg)] + ["--seen-points"] * args.pair_seen_points)
        for f in json.loads((folder / "manifest.json").read_text()).get("failures", []):
            print(f"  not rendered: {f['error']}", flush=True)  # the others are scored
    return sorted(p.parent for p in (folder / "objects").glob("*/item.json"))[:args.pairs]


def pair_fields(obj: Path, args) -> list[Path]:
    """The object's two blocks trained (kept between runs: the pairs' figures are
    registration's, not training's)."""
    return list(trained_pair(obj, args.out / pair_folder("pairs", args), args.pair_steps, args.random_background))


def pair_folder(name: str, args) -> str:
    """``name``, with ``_gap<deg>`` for partial pairs, ``_seen`` for seen points and ``_clean``
    for clean renders (each such corpus has its own folder and fields); for the fields'
    folder (``pairs``) also ``_steps<N>`` when they are trained other than 1000 steps."""
    steps = f"_steps{args.pair_steps}" if name == "pairs" and args.pair_steps != 1000 else ""
    return (name + (f"_gap{args.pair_gap_deg:g}" if args.pair_gap_deg else "") + ("_seen" if args.pair_seen_points else "")
            + ("_clean" if args.pair_clean_renders else "") + steps)


def pair_overlap(src, tgt, truth: np.ndarray) -> float:
    from core.register.field import CleanConfig, surface_points
    from scipy.spatial import cKDTree

    v, opaque = 0.02 * tgt.diagonal, CleanConfig.surface_opacity
    ps, pt = surface_points(src.gaussians, v, opaque)[0], surface_points(tgt.gaussians, v, opaque)[0]
    return float((cKDTree(pt).query(ps @ truth[:3, :3].T + truth[:3, 3])[0] < 2 * v).mean())


def seen_overlap(obj: Path) -> float:
    """The fraction of the source block's sparse points (datagen surface samples) that the
    target block holds too, both taken to the world: with ``--seen-points`` the share of the
    source's seen surface that the target's views see too (1 without it, where every block
    holds every sample)."""
    from core.io.colmap import read_colmap
    from scipy.spatial import cKDTree

    blocks = json.loads((obj / "registration.json").read_text())["blocks"]
    world = [apply(np.array(b["target_from_source"]), read_colmap(obj / "blocks" / f"block_{i}" / "sparse" / "0").points)
             for i, b in enumerate(blocks)]
    scale = np.linalg.norm(world[0].max(0) - world[0].min(0))
    return float((cKDTree(world[0]).query(world[1])[0] < 1e-4 * scale).mean())


RECIPE = "recipe"  # the classical baseline as Open3D's tutorial has it (``recipe_pose``)


def recipe_pose(source: Path, target: Path, seed: int = 0) -> np.ndarray:
    """``target_from_source [4, 4]`` by FPFH + RANSAC + ICP as Open3D's global-registration
    tutorial runs them, the baseline #13 names: on Tessera's cleaned surface points (voxel v =
    0.02 of the target's robust diagonal, normals at 2 v, FPFH at 5 v), each source point
    matched to its nearest target FPFH (no colour, one way), RANSAC's most-inlier hypothesis
    at 1.5 v (edge-length check 0.9, up to 100 000 triples), point-to-plane ICP at 0.4 v. None
    of what ``register`` adds: colour in the descriptors, matches both ways, hypotheses judged
    on the whole surface, half-turns, the photos' check, the success gate."""
    from scipy.spatial import cKDTree

    from core.register.classical import make_cloud
    from core.register.field import CleanConfig, load_field
    from core.register.icp import icp
    from core.register.ransac import ransac

    src, tgt = load_field(source), load_field(target)
    v = 0.02 * tgt.diagonal
    cs, ct = make_cloud(src, v, CleanConfig.surface_opacity), make_cloud(tgt, v, CleanConfig.surface_opacity)
    corr = np.c_[np.arange(len(cs.coarse)), cKDTree(ct.features).query(cs.features, k=1)[1]]
    coarse = ransac(cs.coarse, ct.coarse, corr, 1.5 * v, np.random.default_rng(seed), max_hypotheses=100_000)
    return icp(cs.fine, ct.fine, coarse.target_from_source, [0.4 * v], tgt_normals=ct.fine_normals).target_from_source


def registered_pose(source: Path, target: Path, method: str, args) -> np.ndarray:
    """``target_from_source`` by ``method`` (``RECIPE`` or a ``register`` method);
    ``RegistrationFailed`` where ``register`` refuses."""
    from core.register.pipeline import Method

    if method == RECIPE:
        return recipe_pose(source, target)
    return register(RegisterConfig(source=source, target=target, method=Method(method),
                                   turns=not args.no_turns)).target_from_source


def pair_row(obj: Path, args, methods: list[str]) -> dict:
    from core.register.field import load_field
    from core.register.pipeline import RegistrationFailed

    fields = pair_fields(obj, args)
    truth = pair_truth(obj)
    verts = np.load(obj / "mesh.npz")["vertices"]
    diag = float(np.linalg.norm(verts.max(0) - verts.min(0)))
    world_from_source = np.array(json.loads((obj / "registration.json").read_text())["blocks"][1]["target_from_source"])
    centre = apply(np.linalg.inv(world_from_source), (verts.max(0) + verts.min(0))[None] / 2)[0]
    row = dict(object=obj.name, overlap=pair_overlap(load_field(fields[1]), load_field(fields[0]), truth),
               seen_overlap=seen_overlap(obj), diag=diag)
    for m in methods:
        t0 = time.perf_counter()
        try:
            est = registered_pose(fields[1], fields[0], m, args)
            res = dict(rotation_deg=rotation_error_deg(est, truth), **translation_errors(est, truth, centre, diag),
                       failed=False)
        except RegistrationFailed as e:
            res = dict(rotation_deg=180.0, translation_pct=float("inf"), translation_origin_pct=float("inf"),
                       failed=True, why=str(e))
        res["seconds"] = time.perf_counter() - t0
        row[m] = res
    return row


def summarise(results: list[dict], label: str) -> str:
    if not results:
        return f"{label}: no pairs"
    r = np.array([x["rotation_deg"] for x in results])
    t = np.array([x["translation_pct"] for x in results])
    ok = lambda a, b: 100 * float(np.mean((r <= a) & (t <= b)))  # noqa: E731
    return (f"{label} ({len(results)} pairs): rotation mean {r.mean():.2f}° median {np.median(r):.2f}° "
            f"p90 {np.percentile(r, 90):.2f}°; translation median {np.median(t):.2f} % of the diagonal; "
            f"success (5°, 5 %) {ok(5, 5):.0f} %, (10°, 10 %) {ok(10, 10):.0f} %; failed "
            f"{sum(x['failed'] for x in results)}; {np.mean([x['seconds'] for x in results]):.1f} s per pair")


def pairs(args) -> dict:
    methods = args.methods.split(",")
    rows = []
    for obj in render_corpus(args.out / pair_folder("corpus", args), args):
        rows.append(pair_row(obj, args, methods))
        x = rows[-1]
        print(f"  {x['object']}: overlap {x['overlap']:.2f} (surface seen by both {x['seen_overlap']:.2f}), " + ", ".join(
            f"{m} {x[m]['rotation_deg']:.2f}° {x[m]['translation_pct']:.2f} %{' (failed)' if x[m]['failed'] else ''}"
            for m in methods), flush=True)
    for m in methods:
        print(f"{m}: " + summarise([x[m] for x in rows], "all"))
        for key, label in (("overlap", "overlap"), ("seen_overlap", "surface seen by both")):
            for lo, hi in ((0, 0.3), (0.3, 0.6), (0.6, 0.8), (0.8, 1.01)):
                print("    " + summarise([x[m] for x in rows if lo <= x[key] < hi],
                                         f"{label} {lo:.1f}-{min(hi, 1):.1f}"))
    return dict(rows=rows)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--downscale", type=float, default=8)
    ap.add_argument("--init-points", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--finetune-steps", type=int, default=1000)
    ap.add_argument("--cases", default="lego,lego_scale,pairs")
    ap.add_argument("--random-background", action="store_true",
                    help="train every field with --random-background (no white haze where photos are transparent)")
    ap.add_argument("--pairs", type=int, default=30, help="datagen objects (test split, held-out categories)")
    ap.add_argument("--pair-views", type=int, default=40)
    ap.add_argument("--pair-resolution", type=int, default=96)
    ap.add_argument("--pair-steps", type=int, default=1000)
    ap.add_argument("--pair-gap-deg", type=float, default=0.0,
                    help="partial pairs: datagen --max-block-gap-deg (views in a band between the blocks left out; "
                         "a wide band wants more --pair-views, e.g. 200 at 120)")
    ap.add_argument("--no-turns", action="store_true", help="register without the photos' check (half-turns and turns about an axis of revolution)")
    ap.add_argument("--pair-clean-renders", action="store_true",
                    help="render the pairs with 32 samples, denoised (default: 8 samples, not denoised)")
    ap.add_argument("--pair-seen-points", action="store_true",
                    help="each block's sparse points only those its views see (datagen --seen-points), as SfM gives")
    ap.add_argument("--methods", default=None, help=f"default: {RECIPE} (the plain FPFH recipe, pairs only), fpfh, "
                    "and learned when its weights exist")
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "lego")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_registration")
    args = ap.parse_args()
    cases = args.cases.split(",")
    if args.methods is None:
        from core.register.train_config import WEIGHTS

        args.methods = f"{RECIPE},fpfh,learned" if WEIGHTS.is_file() else f"{RECIPE},fpfh"
    rows = {}
    if "lego" in cases:
        if not args.data.is_dir():
            raise SystemExit(f"{args.data} is absent: the lego case needs the reference data")
        rows["lego"] = lego(args)
    if "lego_scale" in cases:
        rows["lego_scale"] = lego_scale(args)
    if "pairs" in cases:
        rows["pairs"] = pairs(args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"bench_{'_'.join(cases)}.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
