"""Blockwise training: 1 process × 2 threads against 2 processes × 1 thread (4 blocks),
seam quality with and without consensus (the default, ``p1t2``/``p2t1``: chosen from the
photos, a halo on the datagen town, averaging by owner from the start on the strip; ``halo``
a halo on any scene; averaging by owner from the start, ``average_early``, and with
``--consensus-hold``, ``average_hold``; ADMM and averaging begun when densification stops,
``late``: ``admm``, ``average``, ``average_views``; ADMM from the start; with and without
``--own-pixels``),
the single trainer on the whole scene (DOGS's baseline:
the same steps, and the blocks' total steps), and a projection to several machines.

    .venv/bin/python -m benchmarks.blocks [--scene DIR] [--steps N] [--single-steps N] [--seed S]
        [--snapshot-every N] [--configs p1t2,p2t1,nocons,average,...] [--own-pixels] [--out DIR] [--report-only]

``--scene`` takes a scene folder with a sparse model (e.g. a datagen ``scene`` render; the
README's wide town, whose photos each see about 12 % of it, is ``python -m datagen scene
--layout aerial --out TOWN --images 200 --resolution 256 --seed 0 --blocks 4 --altitude 45
--oblique-deg 20 --samples 16``);
without it a synthetic aerial strip (flat coloured splats on an 8 × 2 ground strip, 48
nadir views at 64×64, rendered by core's rasterizer) is made in ``out/bench_blocks``.
Prints wall time and held-out PSNR per configuration, PSNR on held-out views that straddle
block borders, per block its photos, Gaussians and step time, and the model and inputs of
the multi-machine projection (one machine is all there is to measure). With
``--snapshot-every`` every run's snapshots are scored: the wall time each configuration
takes to reach the single trainer's final PSNR − 0.3 dB (#19: blockwise ≤ 0.6× its wall).
A town run takes hours here: ``--report-only`` rebuilds the report from ``--out``."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from core.blocks.config import BlockwiseConfig
from core.blocks.consensus import ConsensusConfig, Weighting
from core.blocks.train import make_plan, train_blocks
from core.cameras import Camera, intrinsics, rigid_inverse
from core.gaussians import Gaussians
from core.io.colmap import SparseModel, write_colmap
from core.io.scene import read_scene
from core.io.transforms import Frame, write_transforms
from core.splat.data import split_train_test
from core.splat.evaluate import EvalConfig, evaluate_file
from core.splat.render import rasterize
from core.splat.snapshots import FOLDER, read_times, snapshot_path
from core.splat.strategy import DensifyConfig
from core.splat.trainer import TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]


def nadir(eye: np.ndarray, size: int) -> Camera:
    """A camera at ``eye`` looking straight down, image rows along −y."""
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]).T
    world_from_cam[:3, 3] = eye
    return Camera(size, size, intrinsics(0.9 * size, 0.9 * size, size / 2, size / 2), rigid_inverse(world_from_cam))


def synthetic_strip(root: Path, n: int = 6000, views: int = 48, size: int = 64, seed: int = 0) -> Path:
    from PIL import Image

    if (root / "transforms.json").is_file():
        return root
    rng = np.random.default_rng(seed)
    g = Gaussians.random(n, sh_degree=0, seed=seed)
    g.means = np.c_[rng.uniform(-4, 4, n), rng.uniform(-1, 1, n), rng.normal(0, 0.02, n)].astype(np.float32)
    g.log_scales = np.c_[rng.uniform(-3.4, -2.6, (n, 2)), np.full(n, -4.5)].astype(np.float32)
    g.opacity_logits = np.full(n, 3.0, np.float32)
    t = [torch.tensor(a) for a in (g.means, g.quats, g.log_scales, g.opacity_logits, g.sh)]
    frames = []
    for i in range(views):
        x = -3.8 + 7.6 * (i // 2) / (views // 2 - 1)
        cam = nadir(np.array([x, 0.45 * (1 if i % 2 else -1), 1.3]), size)
        out = rasterize(*t, torch.tensor(cam.K, dtype=torch.float32),
                        torch.tensor(cam.cam_from_world, dtype=torch.float32), size, size, background=torch.ones(3))
        path = root / "images" / f"{i:03d}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray((out.rgb.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)).save(path)
        frames.append(Frame(path, cam, "test" if i % 8 == 3 else "train"))
    write_transforms(root / "transforms.json", frames)
    pts = g.means + rng.normal(scale=0.01, size=g.means.shape)
    write_colmap(root / "sparse" / "0", SparseModel(frames, pts, np.clip(g.base_colors * 255, 0, 255).astype(np.uint8)),
                 root / "images")
    return root


def straddling(cfg: BlockwiseConfig, scene) -> set[str]:
    """Held-out views whose visible sparse points fall in ≥ 2 blocks (≥ 10 % each)."""
    train_f, test_f = split_train_test(scene, cfg.train.test_every)
    plan = make_plan(cfg, scene, train_f)
    names = set()
    for f in test_f:
        uv, z = f.camera.project(scene.points)
        vis = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < f.camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < f.camera.height)
        share = [plan.part.inside(scene.points[vis], b, enlarged=False).mean() for b in range(len(plan.blocks))]
        if sum(s >= 0.1 for s in share) >= 2:
            names.add(f.image_path.stem)
    return names


def run(cfg: BlockwiseConfig | TrainConfig) -> dict:
    """Wall time and held-out PSNR (mean and per view) of one blockwise run, or of the single
    trainer on the whole scene (DOGS's baseline); with snapshots, the held-out PSNR of each
    (``curve``: [(step, wall s, PSNR)], scored after the run, outside its clock). Kept in
    ``OUT/bench_run.json`` for ``--report-only``."""
    t0 = time.perf_counter()
    if isinstance(cfg, TrainConfig):
        train(cfg)
        ply = Path(cfg.out) / "gaussians.ply"
    else:
        ply = train_blocks(cfg)
    wall = time.perf_counter() - t0
    tc = cfg if isinstance(cfg, TrainConfig) else cfg.train
    rep = _score(tc, ply, None)
    result = dict(wall=wall, psnr=rep["psnr"], views={v["view"]: v["psnr"] for v in rep["views"]},
                  curve=scored_snapshots(tc))
    (Path(tc.out) / "bench_run.json").write_text(json.dumps(result))
    return result


def _score(tc: TrainConfig, path: Path, out: Path | None) -> dict:
    return evaluate_file(EvalConfig(scene=tc.scene, gaussians=path, background=tc.background, out=out))


def scored_snapshots(tc: TrainConfig) -> list[tuple[int, float, float]]:
    """[(step, wall s, held-out PSNR)] of the run's snapshots (each scored once: its report is kept)."""
    curve = []
    for t in read_times(Path(tc.out)):
        out = Path(tc.out) / FOLDER / f"eval_{t['step']:06d}"
        if (out / "report.json").is_file():
            psnr = json.loads((out / "report.json").read_text())["psnr"]
        else:
            psnr = _score(tc, snapshot_path(tc.out, t["step"]), out)["psnr"]
        curve.append((t["step"], t["wall_s"], psnr))
    return curve


def stored(cfg: BlockwiseConfig | TrainConfig) -> dict | None:
    """``--report-only``: a run's result from its output folder: ``bench_run.json``, or for a
    run cut short or written before that file existed, its snapshots (the wall time is the
    last snapshot's; the final PSNR that of the last snapshot; None without snapshots)."""
    tc = cfg if isinstance(cfg, TrainConfig) else cfg.train
    path = Path(tc.out) / "bench_run.json"
    if path.is_file():
        return json.loads(path.read_text())
    curve = scored_snapshots(tc)
    if not curve:
        return None
    last = snapshot_path(tc.out, curve[-1][0])
    rep = json.loads((Path(tc.out) / FOLDER / f"eval_{curve[-1][0]:06d}" / "report.json").read_text())
    print(f"  ({tc.out}: no bench_run.json; from its snapshots up to step {curve[-1][0]} of {tc.steps}, {last.name})")
    return dict(wall=curve[-1][1], psnr=rep["psnr"], views={v["view"]: v["psnr"] for v in rep["views"]},
                curve=curve, partial=curve[-1][0] < tc.steps)


def time_to(curve: list, target: float) -> tuple[int, float] | None:
    """(step, wall s) of the first snapshot at or above ``target`` dB, None if none is."""
    return next(((step, wall) for step, wall, p in curve if p >= target), None)


def block_stats(cfg: BlockwiseConfig, scene) -> list[dict]:
    """Per block of a finished run: views, Gaussians at the end, steps, mean step time, lr
    scales (as saved since 2026-12-25: 1 for runs before)."""
    train_f, _ = split_train_test(scene, cfg.train.test_every)
    plan = make_plan(cfg, scene, train_f)
    out = []
    for b, blk in enumerate(plan.blocks):
        state = torch.load(Path(cfg.train.out) / "blocks" / f"block_{b}" / "checkpoint.pt", weights_only=False,
                           map_location="cpu")
        log = state["log"]
        out.append(dict(views=len(blk.cameras), gaussians=log[-1]["gaussians"], steps=len(log),
                        step_s=float(np.mean([r["seconds"] for r in log])), lr=state.get("lr_scale", 1.0),
                        means_lr=state.get("means_lr_scale", 1.0)))
    return out


def projection(step_s: float, steps: int, rounds: int, payload: float, reduce_s: float):
    """Ring all-reduce: each machine sends and receives 2 (M − 1)/M × payload per round.
    Prints the model at full length; returns it as ``wall(n_steps, n_rounds, gbit, m)``."""
    def comm(n_rounds: int, gbit: float, m: int) -> float:
        return n_rounds * (2 * (m - 1) / m * payload * 8 / (gbit * 1e9) + 2 * (m - 1) * 50e-6)

    def wall(n_steps: int, n_rounds: int, gbit: float = 1, m: int = 4) -> float:
        return n_steps * step_s + comm(n_rounds, gbit, m)

    print("\nprojection, one block per machine (K = M), same steps per block:")
    print(f"  inputs: slowest block's step {step_s * 1000:.1f} ms (measured at its own size), "
          f"{steps} steps, {rounds} consensus rounds, all-reduce payload {payload / 1e6:.2f} MB per round "
          f"(measured S × P; {reduce_s * 1000:.1f} ms per all-reduce between 2 processes here)")
    print("  model: wall = steps × step + rounds × (2 (M−1)/M × payload / bandwidth + 2 (M−1) × 50 µs)")
    for m in (4, 8, 16):
        line = [f"{gbit:2d} Gbit/s {wall(steps, rounds, gbit, m):7.1f} s (comm {comm(rounds, gbit, m):5.2f} s)"
                for gbit in (1, 10)]
        print(f"  M = {m:2d}: " + "   ".join(line))
    return wall


CONFIGS = ("p1t2", "p2t1", "nocons", "admm", "average", "average_views", "nocons_own", "average_own", "admm_own",
           "average_early", "average_hold", "admm_early", "halo", "single", "single4")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", type=Path)
    ap.add_argument("--steps", type=int, default=600, help="steps of every block (and of the 'single' run)")
    ap.add_argument("--single-steps", type=int, help="steps of the 'single4' run (default: 4 × --steps, the "
                                                     "blocks' total)")
    ap.add_argument("--snapshot-every", type=int, default=0,
                    help="score a snapshot every N steps of each run: time to the single trainer's PSNR − 0.3 dB")
    ap.add_argument("--no-visibility-lr", action="store_true",
                    help="blocks with one trainer's lrs (the runs before 2026-12-25 evening)")
    ap.add_argument("--sh-degree", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0, help="every run's seed")
    ap.add_argument("--own-pixels", action="store_true",
                    help="every blockwise run with --own-pixels (a block renders and learns its own tiles only)")
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"which runs, of {', '.join(CONFIGS)}")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_blocks")
    ap.add_argument("--report-only", action="store_true",
                    help="no training: report the runs already in --out (same arguments as when they ran)")
    args = ap.parse_args()
    scene_dir = args.scene or synthetic_strip(ROOT / "out" / "bench_blocks" / "strip")
    out, single_steps = args.out, args.single_steps or 4 * args.steps
    if args.seed:  # each seed's runs in their own folders
        out = out / f"seed_{args.seed}"
    chosen = [c.strip() for c in args.configs.split(",") if c.strip()]
    if unknown := set(chosen) - set(CONFIGS):
        ap.error(f"unknown --configs {sorted(unknown)}: choose from {', '.join(CONFIGS)}")

    def schedule(steps: int) -> dict:
        snap = args.snapshot_every * steps // args.steps if args.snapshot_every else 0  # the same count of snapshots
        return dict(scene=scene_dir, steps=steps, sh_degree=args.sh_degree, checkpoint_every=10**6, seed=args.seed,
                    snapshot_every=snap, densify=DensifyConfig(refine_start=100, refine_every=50,
                                                               refine_stop=steps // 2, reset_every=10**6))

    def blockwise(out_dir, workers, threads, consensus=ConsensusConfig(), own_pixels=False):
        return BlockwiseConfig(TrainConfig(out=out_dir, threads=threads, **schedule(args.steps)), blocks=4,
                               workers=workers, consensus=consensus, own_pixels=own_pixels or args.own_pixels,
                               visibility_lr=not args.no_visibility_lr)

    none = ConsensusConfig(start=10**9, halo=False)
    late = dict(interval=20, start=args.steps // 2)  # rounds from the end of densification (schedule above)
    average = ConsensusConfig(averaging=True, hold=False, halo=False, **late)
    admm = ConsensusConfig(averaging=False, halo=False, **late)

    configs = {
        "p1t2": ("1 process x 2 threads", blockwise(out / "p1t2", 1, 2)),
        "p2t1": ("2 processes x 1 thread", blockwise(out / "p2t1", 2, 1)),
        "nocons": ("2 processes, no consensus", blockwise(out / "nocons", 2, 1, none)),
        "admm": ("2 processes, ADMM (late)", blockwise(out / "admm", 2, 1, admm)),
        "average": ("2 processes, averaging (owner, late)", blockwise(out / "average", 2, 1, average)),
        "average_views": ("2 processes, averaging (views, late)", blockwise(
            out / "average_views", 2, 1, ConsensusConfig(averaging=True, weighting=Weighting.VIEWS, halo=False,
                                                         **late))),
        "nocons_own": ("2 processes, own pixels, no consensus", blockwise(out / "nocons_own", 2, 1, none, True)),
        "average_own": ("2 processes, own pixels, averaging (late)", blockwise(out / "average_own", 2, 1, average,
                                                                              True)),
        "admm_own": ("2 processes, own pixels, ADMM (late)", blockwise(out / "admm_own", 2, 1, admm, True)),
        "average_early": ("2 processes, averaging (owner, trained) from the start", blockwise(
            out / "average_early", 2, 1, ConsensusConfig(interval=20, averaging=True, start=0, hold=False,
                                                         halo=False))),
        "average_hold": ("2 processes, averaging (owner, held) from the start", blockwise(
            out / "average_hold", 2, 1, ConsensusConfig(interval=20, averaging=True, start=0, hold=True, halo=False))),
        "admm_early": ("2 processes, ADMM from the start", blockwise(out / "admm_early", 2, 1, ConsensusConfig(
            interval=20, averaging=False, start=0, halo=False))),
        "halo": ("2 processes, halo exchange every 20 steps", blockwise(out / "halo", 2, 1, ConsensusConfig(
            interval=20, halo=True))),
        "single": (f"single trainer, {args.steps} steps", TrainConfig(out=out / "single", threads=2,
                                                                      **schedule(args.steps))),
        "single4": (f"single trainer, {single_steps} steps", TrainConfig(out=out / "single4", threads=2,
                                                                         **schedule(single_steps))),
    }
    results = {}
    for key in chosen:
        if args.report_only:
            if (found := stored(configs[key][1])) is not None:
                results[key] = found
            continue
        print(f"running {configs[key][0]} ...", flush=True)
        results[key] = run(configs[key][1])
    report(args, scene_dir, configs, results)


def report(args, scene_dir: Path, configs: dict, results: dict) -> None:
    scene = read_scene(scene_dir)
    seam = straddling(configs["p2t1"][1], scene)
    print(f"\nscene {scene_dir}: {len(scene.frames)} views, {len(scene.points)} sparse points, 4 blocks, "
          f"{args.steps} steps per block")
    for key, r in results.items():
        seam_psnr = np.mean([r["views"][v] for v in seam]) if seam else float("nan")
        cut = f"  (cut short: step {r['curve'][-1][0]})" if r.get("partial") else ""
        print(f"  {configs[key][0]:32s} wall {r['wall']:7.1f} s  held-out PSNR {r['psnr']:.2f} dB  "
              f"seam views ({len(seam)}) {seam_psnr:.2f} dB{cut}")
    if "p1t2" in results and "p2t1" in results:
        a, b = results["p1t2"], results["p2t1"]
        print(f"  2 processes against 1: {a['wall'] / b['wall']:.2f}x at {a['psnr'] - b['psnr']:+.2f} dB")
    stats = {key: block_stats(configs[key][1], scene) for key in ("p1t2", "p2t1") if key in results}
    for key, per_block in stats.items():
        print(f"  blocks of '{configs[key][0]}':")
        for b, st in enumerate(per_block):
            print(f"    block {b}: {st['views']} views, {st['gaussians']} Gaussians, {st['steps']} steps, "
                  f"{st['step_s'] * 1000:.1f} ms per step, lrs x {st['lr']:.2f} (position x {st['means_lr']:.2f})")
    base = results.get("single4")
    if base and base["curve"]:
        target = base["psnr"] - 0.3
        print(f"\ntime to the single trainer's final PSNR - 0.3 dB = {target:.2f} dB (snapshots every "
              f"{args.snapshot_every} block steps):")
        for key, r in results.items():
            hit = time_to(r["curve"], target)
            curve = "  ".join(f"{s}:{p:.2f}" for s, _, p in r["curve"])
            when = (f"step {hit[0]}, {hit[1]:.1f} s = {hit[1] / base['wall']:.2f}x the single trainer's wall"
                    if hit else "not reached")
            print(f"  {configs[key][0]:32s} {when}\n    curve (step:dB) {curve}")
    if "p2t1" in results:
        project(args, configs, results, base, stats)


def project(args, configs: dict, results: dict, base: dict | None, stats: dict) -> None:
    """The projection to M machines from the 2-worker run's consensus (rounds, payload,
    measured all-reduce) and the slowest block's measured step: at 2 threads from the
    1-process run when it ran, else at 1 thread from the 2-worker run (a core per block)."""
    state = torch.load(configs["p2t1"][1].train.out / "blocks" / "consensus_rank0.pt", weights_only=False)
    hist = state["consensus"]["history"]
    if state["consensus"]["config"].get("halo"):  # the method the run resolved (train.resolve_consensus)
        if not state["consensus"].get("exchanges"):  # a run from before they were recorded, or none yet
            print("\n(no projection: this halo run recorded no exchanges)")
            return
        return project_halo(args, configs, results, base, stats, state["consensus"]["exchanges"])
    z = state["consensus"]["z_prev"]
    payload = (z.numel() + z.shape[0] + 2) * 8 if z is not None else 0
    reduce_s = float(np.mean([h.get("reduce_s", 0.0) for h in hist])) if hist else 0.0
    timed = "p1t2" if "p1t2" in stats else "p2t1"
    slowest = max(st["step_s"] for st in stats[timed])
    print(f"\n(block steps timed in '{configs[timed][0]}')")
    model = projection(slowest, args.steps, len(hist), payload, reduce_s)
    hit = time_to(results["p2t1"]["curve"], base["psnr"] - 0.3) if base and base["curve"] else None
    if hit:
        rounds = sum(h["step"] <= hit[0] for h in hist)
        versus_single(model(hit[0], rounds), base)


def versus_single(t4: float, base: dict) -> None:
    """The projected wall ``t4`` to the target on 4 machines against the single trainer's."""
    single_hit = time_to(base["curve"], base["psnr"] - 0.3)
    print(f"  to the target on M = 4 (1 Gbit/s): {t4:.1f} s, {base['wall'] / t4:.1f}x faster than the single "
          f"trainer's whole run ({base['wall']:.1f} s), {single_hit[1] / t4:.1f}x than its time to the "
          f"target ({single_hit[1]:.1f} s)")


def own_work(exchange: dict) -> float:
    """Seconds of a recorded halo exchange's own work per block (the record counts the
    process's blocks as ``local_blocks``, ``blocks`` before 2026-12-24)."""
    return exchange["local_s"] / exchange.get("local_blocks", exchange.get("blocks"))


def halo_projection(step_s: float, exchanges: list[dict], m: int):
    """A halo on M = K machines, one block each: ``wall(n_steps, gbit)`` = steps × the slowest
    block's step + each exchange up to that step: the block's own work (payload, rebuild;
    measured here) and a ring all-gather in which the machine receives every other block's
    payload at ``gbit`` plus (M − 1) × 50 µs. ``all_gather_object`` pads every payload to the
    largest, so a machine receives (M − 1) × the largest (measured bytes, at the exchange's
    step)."""

    def comm(n_steps: int, gbit: float) -> float:
        total = 0.0
        for e in (e for e in exchanges if e["step"] <= n_steps):
            received = (m - 1) * max(e["sent_bytes"].values())
            total += own_work(e) + received * 8 / (gbit * 1e9) + (m - 1) * 50e-6
        return total

    def wall(n_steps: int, gbit: float = 1) -> float:
        return n_steps * step_s + comm(n_steps, gbit)
    return wall, comm


def project_halo(args, configs: dict, results: dict, base: dict | None, stats: dict, exchanges: list[dict]) -> None:
    """The halo's projection to M = 4 machines (its plan's 4 blocks) from the 2-worker run:
    the slowest block's measured step, and each exchange's measured payloads and own work."""
    timed = "p1t2" if "p1t2" in stats else "p2t1"
    slowest = max(st["step_s"] for st in stats[timed])
    wall, comm = halo_projection(slowest, exchanges, m=4)
    last = exchanges[-1]
    print(f"\n(block steps timed in '{configs[timed][0]}')\nprojection of the halo, one block per machine (M = 4):")
    print(f"  inputs: slowest block's step {slowest * 1000:.1f} ms, {args.steps} steps, {len(exchanges)} exchanges; "
          f"the last exchange's payloads {', '.join(f'{v / 1e6:.1f}' for v in last['sent_bytes'].values())} MB "
          f"per block; measured here between 2 processes: all-gather "
          f"{np.mean([e['gather_s'] for e in exchanges]) * 1000:.0f} ms, own work per block "
          f"{np.mean([own_work(e) for e in exchanges]) * 1000:.0f} ms (means over the exchanges)")
    print("  model: wall = steps × step + Σ exchanges (own work + other blocks' payloads / bandwidth + 3 × 50 µs)")
    if last["step"] < args.steps:
        print(f"  (exchanges recorded to step {last['step']} of {args.steps}: the walls below count none after it)")
    for gbit in (1, 10):
        print(f"  {gbit:2d} Gbit/s: {wall(args.steps, gbit):7.1f} s (exchanges {comm(args.steps, gbit):6.1f} s)")
    hit = time_to(results["p2t1"]["curve"], base["psnr"] - 0.3) if base and base["curve"] else None
    if hit:
        versus_single(wall(hit[0]), base)


if __name__ == "__main__":
    main()
