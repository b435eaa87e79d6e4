"""Pose refinement on NeRF-synthetic lego: cameras perturbed, refined while training,
scored against the truth and against training on the true poses (same process, same steps).

    .venv/bin/python -m benchmarks.poses [--steps 3000] [--downscale 4] [--tiers zero,a,b]

Tiers: ``zero`` the true poses themselves refined (how far refinement drifts from the truth);
``a`` every training camera rotated by 3° and moved by 3 % of the extent (SfM-like;
``a6``, ``a10``: 6° / 6 % and 10° / 10 %, the basin between a and b);
``b`` BARF's protocol (se(3) noise, σ 0.15 per component: rotation in radians, about 15°
RMS, translation in the scene's own units, composed on the world side as BARF perturbs
NeRF-synthetic: each camera turned about the object; ``perturb``). Every 8th view is held
out; held-out PSNR is given with the test poses as they are and after test-time pose fitting (BARF's protocol).
The true-pose run also prints its localization floor: every 4th training camera fitted
alone from its true pose against the model trained on the true poses (``localization_floor``).
Needs ../shared/data/lego beside the checkout.

``--town DIR`` adds the aerial tier: a datagen town (``python -m datagen scene --layout
aerial --rotation-sigma-deg 3``) whose training cameras are taken from its priors alone
(GPS-like positions, σ 3 m by default, and noisy rotations; no SfM, so no sparse points:
the Gaussians start at random points in view), refined in training, against training on
the town's true cameras; every 8th view is held out at its true pose.

``--herz`` adds the real capture: Strecha's Herz-Jesus-P8 (../shared/data/strecha; 8
photos along a façade, the middle one, ``--herz-test``, held out: both its neighbours see
what it shows, where the end photo is half unseen and scored 13.5-19.0 dB on three seeds
with the same cameras) mapped by ``core sfm`` at ``--herz-size`` px, trained on its SfM
cameras (frozen), with ``--refine-poses`` from them (as it is, and with a prior on each
correction, ``--herz-prior-deg`` / ``--herz-prior-pct``: SfM-like expected errors), and
again with each run's refined cameras (``OUT/cameras``) frozen: #12 asks the retrain to beat
the SfM cameras held out. Camera
errors are against the laser-scan ground truth after a similarity (median rotation, centre
error in mm).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from core.io.colmap_text import write_colmap_text
from core.io.scene import read_scene
from core.io.transforms import write_transforms
from core.sfm.poses import compare_poses
from core.splat.data import scene_extent, split_train_test
from core.splat.poses import PoseConfig, fit_pose, gauge_to_initial, perturb, pose_corrections, se3_log
from core.splat.strategy import DensifyConfig
from core.splat.trainer import TrainConfig, Trainer

ROOT = Path(__file__).resolve().parents[1]
HERZ = ROOT.parent / "shared" / "data" / "strecha" / "Herz-Jesus-P8"
TIERS = {"a": dict(rotation_deg=3.0, translation=0.03, protocol="fixed"),
         "a6": dict(rotation_deg=6.0, translation=0.06, protocol="fixed"),  # the basin, between a and b
         "a10": dict(rotation_deg=10.0, translation=0.10, protocol="fixed"),
         "zero": dict(rotation_deg=0.0, translation=0.0, protocol="fixed"),
         # BARF's σ 0.15 per component (``rotation_deg`` holds radians here), the translation
         # in NeRF-synthetic's own units (its cameras 4.03 from the object), not × extent (5.1)
         "b": dict(rotation_deg=0.15, translation_world=0.15, protocol="barf")}


POSE_ARGS = ("solver", "start", "relax", "direct_blur", "features", "opacity_reset", "sh_hold", "blur_steps",
             "sweeps", "prior_deg", "prior_pct")


def noisy_scene(data: Path, out: Path, tier: str, seed: int = 0) -> tuple[Path, dict, dict]:
    """A scene folder whose training cameras are perturbed (held-out ones exact);
    returns (folder, true cam_from_world of the training frames by name, perturbed ones)."""
    scene = read_scene(data, load_points=False)
    train, test = split_train_test(scene, 8)
    V = np.stack([f.camera.cam_from_world for f in train])
    extent = scene_extent([f.camera for f in train])
    t = TIERS[tier]
    translation = t["translation_world"] if "translation_world" in t else t["translation"] * extent
    Vn = perturb(V, t["rotation_deg"], translation, seed=seed, protocol=t["protocol"])
    frames = [dataclasses.replace(f, camera=dataclasses.replace(f.camera, cam_from_world=v), split="train")
              for f, v in zip(train, Vn)] + [dataclasses.replace(f, split="test") for f in test]
    write_transforms(out / "transforms.json", frames)
    return out, {f.name: f.camera.cam_from_world for f in train}, {f.name: v for f, v in zip(train, Vn)}


def town_scene(town: Path, out: Path) -> tuple[Path, dict, dict]:
    """The datagen town with its training cameras at the priors (``priors.json``: position
    and rotation), held-out ones true; returns (folder, true and prior cam_from_world of the
    training frames by name)."""
    scene = read_scene(town, load_points=False)
    pri = json.loads((town / "priors.json").read_text())
    by_file = {(town / e["file_path"]).resolve(): e for e in pri["frames"]}
    if any("rotation_cam_from_world" not in e for e in pri["frames"]):
        raise SystemExit(f"{town}: its priors have no rotations; render it with --rotation-sigma-deg 3")
    train, test = split_train_test(scene, 8)
    frames, noisy = [], {}
    for f in train:
        e = by_file[Path(f.image_path).resolve()]
        V = np.eye(4)
        V[:3, :3] = np.array(e["rotation_cam_from_world"])
        V[:3, 3] = -V[:3, :3] @ np.array(e["position"])
        frames.append(dataclasses.replace(f, camera=dataclasses.replace(f.camera, cam_from_world=V), split="train"))
        noisy[f.name] = V
    frames += [dataclasses.replace(f, split="test") for f in test]
    write_transforms(out / "transforms.json", frames)
    return out, {f.name: f.camera.cam_from_world for f in train}, noisy


def run(scene: Path, out: Path, args, refine: bool) -> tuple[Trainer, float]:
    pose = {k: getattr(args, k) for k in POSE_ARGS if getattr(args, k) is not None}
    extra = {} if getattr(args, "lr_means_final", None) is None else dict(lr_means_final=args.lr_means_final)
    cfg = TrainConfig(scene=scene, out=out, steps=args.steps, downscale=args.downscale, background="white", **extra,
                      seed=getattr(args, "seed", 0),
                      init_points=args.init_points, refine_poses=refine, checkpoint_every=10 ** 9,
                      pose=PoseConfig(**pose), densify=DensifyConfig(refine_stop=int(0.6 * args.steps)))
    trainer = Trainer(cfg)
    t0 = time.perf_counter()
    while trainer.step_count < cfg.steps:
        trainer.step()
    return trainer, time.perf_counter() - t0


def errors(cams: dict, truth: dict, extent: float) -> dict:
    e = compare_poses(cams, truth)
    return dict(rot_median=float(np.median(e["rotation_deg"])), rot_mean=float(np.mean(e["rotation_deg"])),
                trans_median_pct=float(100 * np.median(e["center"]) / extent),
                center_median=float(np.median(e["center"])),
                rot_shared_cam_deg=shared_rotation(cams, truth).tolist())


def shared_rotation(cams: dict, truth: dict) -> np.ndarray:
    """``[3]`` degrees: the mean rotation error in the cameras' own frames (x right, y down, z
    forward), after the Sim3 that takes ``cams`` onto ``truth`` (``gauge_to_initial``). A
    similarity turns every camera in the world frame, so it cannot remove an error all
    cameras share in their own frames (every camera pitched down alike)."""
    names = sorted(set(cams) & set(truth))
    est, true = np.stack([cams[n] for n in names]), np.stack([truth[n] for n in names])
    aligned, _ = gauge_to_initial(est, true)
    return camera_frame_rotations(aligned, true).mean(0)


def camera_frame_rotations(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``[C, 3]`` degrees: the rotation vector ω of each ``est = exp(ω, ν) · ref`` (cam_from_world
    ``[C, 4, 4]``), in the camera's own frame."""
    return np.rad2deg(se3_log(est @ np.linalg.inv(ref))[:, :3])


def refined_cams(trainer: Trainer) -> dict:
    from core.splat.refined import refined_frames

    frames, _, _ = refined_frames([v.frame for v in trainer.train_views], trainer.refined_cameras(),
                                  trainer.poses.focal_scale())
    return {f.name: f.camera.cam_from_world for f in frames}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--downscale", type=float, default=4)
    ap.add_argument("--tiers", default="zero,a,b")
    ap.add_argument("--init-points", type=int, default=20_000)
    for name in POSE_ARGS:  # PoseConfig's defaults unless given
        typ = type(getattr(PoseConfig(), name))
        if typ is bool:
            ap.add_argument("--" + name.replace("_", "-"), action="store_true", default=None)
        else:
            ap.add_argument("--" + name.replace("_", "-"), type=str if typ.__module__ != "builtins" else typ)
    ap.add_argument("--lr-means-final", type=float, help="final position lr of the training (× extent)")
    ap.add_argument("--test-pose-iters", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0, help="the trainings' seed (view order, initial points)")
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "lego")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_poses")
    ap.add_argument("--town", type=Path, help="a datagen aerial town with rotation priors: the aerial tier")
    ap.add_argument("--herz", action="store_true", help="the real capture: Herz-Jesus-P8 on its SfM cameras")
    ap.add_argument("--herz-size", type=int, default=1024, help="larger side of the photos SfM maps")
    ap.add_argument("--herz-downscale", type=float, help="training downscale of those photos (default: to 192 px)")
    ap.add_argument("--herz-test", default="0004", help="the held-out photo (stem)")
    ap.add_argument("--herz-prior-deg", type=float, default=0.1,
                    help="the prior run's --pose-prior-deg (0 with --herz-prior-pct 0: no prior run)")
    ap.add_argument("--herz-prior-pct", type=float, default=0.1, help="the prior run's --pose-prior-pct")
    ap.add_argument("--herz-steps", type=int, default=2000)
    args = ap.parse_args()
    tiers = [t for t in args.tiers.split(",") if t]  # --tiers "" with --town or --herz: those only
    rows = lego_rows(args, tiers) if tiers else []
    if args.town is not None:
        rows += town_rows(args)
    if args.herz:
        rows += herz_rows(args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(rows, indent=2))


def lego_rows(args, tiers: list[str]) -> list[dict]:
    if not args.data.is_dir():
        raise SystemExit(f"{args.data} is absent: this benchmark needs the reference data")
    rows = []
    gt, secs = run(args.data, args.out / "true", args, refine=False)
    rows.append(dict(run="true poses", time_s=secs, **score(gt, args), floor=localization_floor(gt)))
    print_row(rows[-1])
    for tier in tiers:
        folder = args.out / f"noisy_{tier}"
        folder.mkdir(parents=True, exist_ok=True)
        scene, truth, noisy = noisy_scene(args.data, folder, tier)
        before = errors(noisy, truth, gt.extent)
        trainer, secs = run(scene, args.out / f"refined_{tier}", args, refine=True)
        after = errors(refined_cams(trainer), truth, gt.extent)
        rows.append(dict(run=f"tier {tier}", time_s=secs, before=before, after=after, **score(trainer, args)))
        print_row(rows[-1])
    return rows


def town_rows(args) -> list[dict]:
    """The aerial tier: true cameras against the priors refined (same steps, no downscale)."""
    targs = argparse.Namespace(**{**vars(args), "downscale": 1.0})
    rows = []
    gt, secs = run(args.town, args.out / "town_true", targs, refine=False)
    rows.append(dict(run="town true", time_s=secs, **score(gt, targs)))
    print_row(rows[-1])
    folder = args.out / "town_priors"
    folder.mkdir(parents=True, exist_ok=True)
    scene, truth, noisy = town_scene(args.town, folder)
    before = errors(noisy, truth, gt.extent)
    trainer, secs = run(scene, args.out / "town_refined", targs, refine=True)
    after = errors(refined_cams(trainer), truth, gt.extent)
    rows.append(dict(run="town priors", time_s=secs, before=before, after=after, **score(trainer, targs)))
    print_row(rows[-1])
    return rows


def herz_scene(out: Path, size: int, test: str) -> tuple[Path, dict]:
    """Herz-Jesus-P8's photos at ``size`` px mapped by ``core sfm`` (once) into ``out/sfm_SIZE``,
    and that scene with the photo ``test`` (a stem) held out written to ``out/scene_SIZE_TEST``;
    returns (the latter, the true cam_from_world by photo stem)."""
    from benchmarks.datasets import downscale_photos, read_strecha_poses

    if not HERZ.is_dir():
        raise SystemExit(f"{HERZ} is absent: the real-capture tier needs the reference data")
    sfm = out / f"sfm_{size}"
    if not (sfm / "transforms.json").is_file():
        photos = out / f"photos_{size}"
        downscale_photos(HERZ / "images", photos, size)
        subprocess.run([sys.executable, "-m", "core", "sfm", "--images", str(photos), "--out", str(sfm)],
                       cwd=ROOT, check=True)
    scene = out / f"scene_{size}_{test}"
    s = read_scene(sfm)
    frames = [dataclasses.replace(f, split="test" if Path(f.image_path).stem == test else "train") for f in s.frames]
    if all(f.split == "train" for f in frames):
        raise SystemExit(f"--herz-test {test}: no such photo in {sfm}")
    write_transforms(scene / "transforms.json", frames)
    write_colmap_text(scene / "sparse" / "0", frames, s.points, s.colors, Path(frames[0].image_path).parent)
    return scene, {Path(n).stem: V for n, V in read_strecha_poses(HERZ / "gt_dense_cameras").items()}


def by_stem(trainer: Trainer, cams: dict | None = None) -> dict:
    """``{photo stem: cam_from_world}`` of the training cameras (``cams`` by frame name, else
    as the trainer was given them)."""
    cams = cams if cams is not None else {v.frame.name: v.frame.camera.cam_from_world for v in trainer.train_views}
    return {Path(n).stem: V for n, V in cams.items()}


def herz_rows(args) -> list[dict]:
    """The real capture (module docstring): SfM cameras frozen, refined, and the refined ones frozen."""
    downscale = args.herz_downscale or args.herz_size / 192
    hargs = argparse.Namespace(**{**vars(args), "downscale": downscale, "steps": args.herz_steps})
    out = args.out / "herz"
    scene, truth = herz_scene(out, args.herz_size, args.herz_test)
    centres = np.stack([np.linalg.inv(V)[:3, 3] for V in truth.values()])
    extent = float(1.1 * np.linalg.norm(centres - centres.mean(0), axis=1).max())  # scene_extent's, in metres
    rows = []
    sfm, secs = run(scene, out / "sfm_cameras", hargs, refine=False)
    at_sfm = errors(by_stem(sfm), truth, extent)
    rows.append(dict(run="herz sfm", time_s=secs, before=at_sfm, after=at_sfm, **score(sfm, hargs)))
    print_row(rows[-1])
    with_prior = dict(prior_deg=args.herz_prior_deg, prior_pct=args.herz_prior_pct, solver="direct")  # its step's
    runs = [("", "", dict(prior_deg=None, prior_pct=None))]  # PoseConfig's: none
    if args.herz_prior_deg or args.herz_prior_pct:  # 0 and 0: no prior run
        runs.append((f" (prior {args.herz_prior_deg:g}°, {args.herz_prior_pct:g} %)", "_prior", with_prior))
    for label, suffix, prior in runs:
        pargs = argparse.Namespace(**{**vars(hargs), **prior})
        refined, secs = run(scene, out / f"refined{suffix}", pargs, refine=True)
        refined.save_outputs()  # OUT/cameras: the refined cameras as a scene
        after = errors(by_stem(refined, refined_cams(refined)), truth, extent)
        rows.append(dict(run="herz refined" + label, time_s=secs, before=at_sfm, after=after, **score(refined, hargs)))
        print_row(rows[-1])
        again, secs = run(out / f"refined{suffix}" / "cameras", out / f"retrained{suffix}", hargs, refine=False)
        rows.append(dict(run="herz retrained" + label, time_s=secs, **score(again, hargs)))
        print_row(rows[-1])
        print(f"  (centre errors in metres: SfM {at_sfm['center_median'] * 1000:.0f} mm, refined{label} "
              f"{after['center_median'] * 1000:.0f} mm, median; % of the extent {extent:.1f} m above)", flush=True)
    return rows


def localization_floor(trainer: Trainer, every: int = 4, iters: int = 4) -> dict:
    """Every ``every``-th training camera fitted alone (``fit_pose``: Levenberg–Marquardt,
    blur 2 px then none, the Gaussians frozen) from its true pose against ``trainer``'s model,
    trained on the true poses: how far from the truth the best pose for such a model lies,
    which no refinement that trains a model like it can beat. Returns the median rotation
    (degrees) and centre shift (% of the extent), and the mean of the fitted rotations in the
    cameras' own frames (x right, y down, z forward; degrees): the part all cameras share."""
    render = trainer.frozen_render()
    views = trainer.train_views[::every]
    fitted = np.stack([fit_pose(lambda K, V, v=v: render(K, V, v.camera.width, v.camera.height), v.K,
                                v.cam_from_world, v.image, trainer.extent, iters).double().numpy() for v in views])
    true = np.stack([v.cam_from_world.double().numpy() for v in views])
    moved = pose_corrections(fitted, true, trainer.extent)
    return dict(cameras=len(views), rot_median=float(np.median(moved["rotation_deg"])),
                shift_median_pct=float(np.median(moved["center_pct_extent"])),
                mean_rotation_cam_deg=camera_frame_rotations(fitted, true).mean(0).tolist())


def score(trainer: Trainer, args) -> dict:
    plain = trainer.evaluate()
    fitted = trainer.evaluate(test_pose_iters=args.test_pose_iters)
    return dict(psnr=plain["psnr"], psnr_test_pose=fitted["psnr"])


def print_row(r: dict) -> None:
    err = ""
    if "after" in r:
        b, a = r["before"], r["after"]
        err = (f"  rotation median {b['rot_median']:.3f}° -> {a['rot_median']:.3f}° (mean {a['rot_mean']:.3f}°)"
               f"  translation median {b['trans_median_pct']:.2f} % -> {a['trans_median_pct']:.3f} % of extent"
               f"  shared rotation (camera frame) ({', '.join(f'{v:+.3f}' for v in a['rot_shared_cam_deg'])})°")
    if "floor" in r:
        f = r["floor"]
        err = (f"  floor: {f['cameras']} cameras fitted from the truth to this model move {f['rot_median']:.3f}° / "
               f"{f['shift_median_pct']:.3f} % (median); mean rotation in the camera frame "
               f"({', '.join(f'{v:+.3f}' for v in f['mean_rotation_cam_deg'])})°")
    print(f"{r['run']:>10}: held-out PSNR {r['psnr']:.2f} dB, with test-time poses {r['psnr_test_pose']:.2f} dB, "
          f"{r['time_s']:.0f} s{err}", flush=True)


if __name__ == "__main__":
    main()
