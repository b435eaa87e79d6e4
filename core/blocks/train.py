"""Blockwise training with consensus: ``python -m core train --blocks K --workers N``.

The scene is split into K overlapping blocks (``partition``); Gaussians initialised from
points inside two or more enlarged boxes are *shared*: every block containing them holds
a copy, frozen against densification, made one value by ``consensus`` (ADMM from the end
of densification; ``--consensus-averaging``: the owner block's value every 20 steps from the
start, with ``--consensus-hold`` the other blocks leave their copies as it set them). With
``--consensus-halo`` nothing is shared: each Gaussian is trained by the block whose own box
holds it and rendered by the blocks whose photos see it (``halo``). By default the photos
choose (``resolve_consensus``): a halo where each block's photos see much beyond its
enlarged box (oblique aerial or street photos), else averaging from the start. Blocks are
dealt round-robin to N worker processes (spawned here for one machine; under ``torchrun``
the same ``worker`` runs in each launched process, and every launcher must be given the
same command). At the end each block is cropped to its original box (a halo block keeps its
trained Gaussians), shared Gaussians are taken from the consensus z, and one
``gaussians.ply`` is written and evaluated.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import re
import socket
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from ..config import to_jsonable, validate
from ..errors import Interrupted, TesseraError
from ..interrupt import stop_requests
from ..launch import init_gloo, peers_reported, torchrun
from ..gaussians import Gaussians
from ..io.atomic import atomic_write
from ..io.outdir import claim_output
from ..io.ply import read_ply, write_ply
from ..io.scene import read_scene
from ..splat.data import load_views, scene_extent, split_train_test
from ..splat.model import PARAM_NAMES, gaussians_from_params, init_from_points
from ..splat.choices import Device
from ..splat.snapshots import Snapshots
from ..splat.trainer import StepRecord, Trainer, TrainHooks, background_of, check_random_background
from .config import BlockwiseConfig
from . import halo
from .consensus import (BlockDual, Consensus, ConsensusConfig, Weighting, resume_conflicts, shared_width,
                        unflatten)
from .partition import Block, Partition, partition
from .poses import PoseAgreement
from .regions import own_pixels


@dataclass
class Plan:
    """Everything every worker derives identically from the scene and the config."""

    part: Partition | None  # None for a single block
    blocks: list[Block]
    shared_of_point: np.ndarray  # [P] global shared id of each sparse point, −1 if not shared
    n_shared: int
    owner_of_shared: np.ndarray  # [S] the block whose own box holds each shared point, −1 if none
    halo_boxes: list | None = None  # --consensus-halo: each block's halo box (halo.view_boxes)


def make_plan(cfg: BlockwiseConfig, scene, train_frames) -> Plan:
    if scene.points is None or len(scene.points) < 4:
        raise TesseraError("blockwise training needs sparse points (a sparse/ COLMAP model)", cfg.train.scene)
    n_pts = len(scene.points)
    if cfg.blocks == 1:
        blk = Block(0, None, None, None, None, np.arange(n_pts), np.arange(len(train_frames)))
        return Plan(None, [blk], np.full(n_pts, -1), 0, np.zeros(0, int))
    part = partition([f.camera for f in train_frames], scene.points, cfg.blocks, cfg.overlap, cfg.view_share)
    members = np.zeros(n_pts, int)
    for b in part.blocks:
        members[b.points] += 1
        if len(b.cameras) == 0:
            raise TesseraError(f"block {b.index} is seen by no camera; use fewer blocks")
    if consensus_settings(cfg).halo:  # nothing shared: each Gaussian has one trainer (halo.py)
        boxes = halo.view_boxes(part, [f.camera for f in train_frames], scene.points)
        return Plan(part, part.blocks, np.full(n_pts, -1), 0, np.zeros(0, int), boxes)
    shared = np.full(n_pts, -1)
    shared[members >= 2] = np.arange(int((members >= 2).sum()))
    return Plan(part, part.blocks, shared, int((members >= 2).sum()), part.owner(scene.points)[members >= 2])


def block_trainer(cfg: BlockwiseConfig, scene, train_frames, plan: Plan, b: int,
                  hooks: TrainHooks | None = None) -> Trainer:
    blk = plan.blocks[b]
    bg = background_of(cfg.train.background).rgb
    views = load_views(scene, cfg.train.downscale, bg, [train_frames[i] for i in blk.cameras])
    if cfg.own_pixels and plan.part is not None:
        own = plan.part.inside(scene.points, b, enlarged=False)
        views = [own_pixels(v, scene.points, own) for v in views]
    points = blk.points
    if plan.halo_boxes is not None:  # the points its photos see, its own trained, the rest held
        points = np.nonzero(halo.inside(plan.part, plan.halo_boxes[b], scene.points))[0]
    g = init_from_points(scene.points[points], scene.colors[points])
    tags = torch.from_numpy(plan.shared_of_point[points]).long()
    if plan.halo_boxes is not None:
        tags = halo.initial_tags(plan.part, scene.points[points], b)
    pose = cfg.train.pose  # a block's render ends where its (halo) box does, an edge the photo lacks
    pose = dataclasses.replace(pose, min_alpha=BLOCK_POSE_MIN_ALPHA) if pose.min_alpha is None else pose
    bcfg = dataclasses.replace(cfg.train, out=Path(cfg.train.out) / "blocks" / f"block_{b}", pose=pose)
    scale, means = block_lr_scales(cfg, [f.camera for f in train_frames], scene.points, plan, blk)
    return Trainer(bcfg, train_views=views, test_views=[], init=g, tags=tags, hooks=hooks, lr_scale=scale,
                   means_lr_scale=means)


def block_lr_scales(cfg: BlockwiseConfig, cameras, points: np.ndarray, plan: Plan, blk: Block) -> tuple[float, float]:
    """(× every Gaussian lr, × the position lr) of a block (``cameras``: every training
    photo's): with ``--visibility-lr`` the visibility scale, and the position lr also × the
    scene's extent / the block's, so that it is one trainer's in world units (the trainer
    scales it by its own photos' extent; densification's size thresholds and the pose
    steps keep the block's). (1, 1) for one block or without the option."""
    if not cfg.visibility_lr or plan.part is None:
        return 1.0, 1.0
    s = visibility_lr_scale(cameras, points, blk)
    return s, s * scene_extent(cameras) / scene_extent([cameras[i] for i in blk.cameras])


def seen_share(cameras, points: np.ndarray) -> float:
    """The mean over ``cameras`` of the share of ``points [P, 3]`` each sees (0 for none)."""
    return float(np.mean([c.sees(points).mean() for c in cameras])) if len(cameras) and len(points) else 0.0


def visibility_lr_scale(cameras, points: np.ndarray, blk: Block) -> float:
    """√(p_block / p_scene): p_scene the share of the scene's sparse ``points`` a training
    photo (``cameras``, all of them) sees, p_block the share of the block's points its own
    photos see.

    Adam divides a step by the root of the mean squared gradient over recent steps, the
    steps a Gaussian is not seen in (zero gradient) included: a Gaussian seen in a share p
    of the steps moves about lr / √p per step that sees it. One trainer's photos each show
    a small part of a large scene (p ≈ 0.12 on the README's wide town), a block's photos a
    larger part of the block (0.26–0.28 there), so with the same lrs a block moves its
    Gaussians about 1.5× less per photo (the root of the batch-size rule for lrs in batched
    3DGS training, Grendel, has the same cause). × this, a block steps as one trainer would.
    1 where either share is 0."""
    p_scene = seen_share(cameras, points)
    p_block = seen_share([cameras[i] for i in blk.cameras], points[blk.points])
    return math.sqrt(p_block / p_scene) if p_scene > 0 and p_block > 0 else 1.0


# direct pose steps in a block use only the pixels its Gaussians cover (alpha above this):
# strip, 2 blocks, 30 views at 48 px, 2° / 5 % off: 1.97° -> 1.25° (1.96° with all pixels; ADMM then)
BLOCK_POSE_MIN_ALPHA = 0.9


def _dual(trainer: Trainer, dual: BlockDual | None) -> BlockDual:
    """The block's shared rows now (densification moves rows; shared ones keep their order)."""
    tags = trainer.strategy.tags
    rows = torch.nonzero(tags >= 0).squeeze(1)
    if dual is None:
        return BlockDual(rows, tags[rows])
    assert torch.equal(tags[rows], dual.ids), "shared Gaussians changed order"
    dual.rows = rows
    return dual


def _held_rows(cfg: BlockwiseConfig, plan: Plan, b: int, duals: dict[int, BlockDual]):
    """With ``hold`` (averaging by owner): step -> the rows of block ``b``'s copies that
    another block owns (weight 0 in z), from the first round's step on (None: no rows held).
    The shared ids keep their order (``_dual``), so which copies are held is found once."""
    c = cfg.consensus
    if not (c.hold and c.averaging and Weighting(c.weighting) is Weighting.OWNER and plan.n_shared > 0):
        return None
    start, held = consensus_start(cfg), []

    def rows(step: int) -> torch.Tensor | None:
        if step < start:
            return None
        if not held:
            held.append(_copy_weights(Weighting.OWNER, plan, b, None, duals[b]) == 0)
        return duals[b].rows[held[0]]
    return rows


# --consensus-halo left to the photos: a halo where the median block's photos see at least
# this share of their sparse points beyond its enlarged box (halo.seen_beyond), else averaging
# by owner from the start. Measured (2026-12-23, benchmarks.blocks, held-out PSNR against no
# consensus): the datagen town's oblique photos see 0.555-0.571 beyond (halo +0.54 to +4.44 dB
# on 6 seeds, averaging -2.74 to +0.08), the nadir strip's 0.14-0.28 (averaging +0.21 to
# +0.52 dB on 3 seeds, halo -0.03 to -0.37).
AUTO_HALO_SHARE = 0.4


def resolve_consensus(cfg: BlockwiseConfig) -> BlockwiseConfig:
    """``cfg`` with ``--consensus-halo`` decided where it was left to the photos (None):
    shared copies where ``--consensus-averaging`` or ``--consensus-hold`` ask for them (or one
    block has nothing to share); else a halo where the median block's photos see at least
    ``AUTO_HALO_SHARE`` of their sparse points beyond its enlarged box (oblique aerial or
    street photos), averaging by owner from the start where they see less (a nadir survey);
    a ``--resume`` takes the method of the checkpoint it continues. The share grows as the
    blocks shrink (the tests' strip: ~0.2 with 2 blocks, ~0.5 with 4); the threshold was set
    on two scenes cut into 4 blocks.
    Says which on stderr (rank 0; not with ``--progress-json``, whose reader wants its lines);
    refuses consensus options the method never reads (``_refuse_inert_options``)."""
    out, shares, why = _decide_consensus(cfg)
    _refuse_inert_options(cfg.consensus, out.consensus, why)
    launch = torchrun()
    if shares is not None and (launch is None or launch[0] == 0) and not cfg.train.progress_json:
        _say_consensus(out, shares)
    return out


def _decide_consensus(cfg: BlockwiseConfig) -> tuple[BlockwiseConfig, np.ndarray | None, str]:
    """``resolve_consensus``'s choice, the blocks' shares when the photos made it, and who
    made it: "asked", "one block", "checkpoint" or "photos"."""
    c = cfg.consensus
    if c.halo is not None:
        return cfg, None, "asked"
    if cfg.blocks == 1 or c.averaging or c.hold:  # hold refines averaging by owner: it asks for it
        chosen = dataclasses.replace(c, halo=False, averaging=c.averaging or c.hold)
        return dataclasses.replace(cfg, consensus=chosen), None, "one block" if cfg.blocks == 1 else "asked"
    if (saved := _saved_method(cfg)) is not None:  # a resume continues the method it began with
        chosen = dataclasses.replace(c, halo=saved[0], averaging=saved[1])
        return dataclasses.replace(cfg, consensus=chosen), None, "checkpoint"
    scene = read_scene(cfg.train.scene)
    train_frames, _ = split_train_test(scene, cfg.train.test_every)
    plan = make_plan(dataclasses.replace(cfg, consensus=dataclasses.replace(c, halo=False)), scene, train_frames)
    shares = halo.seen_beyond(plan.part, [f.camera for f in train_frames], scene.points)
    use_halo = float(np.median(shares)) >= AUTO_HALO_SHARE
    chosen = dataclasses.replace(c, halo=True) if use_halo else dataclasses.replace(c, halo=False, averaging=True)
    return dataclasses.replace(cfg, consensus=chosen), shares, "photos"


# why an option is not read, by the method that does not read it
INERT_WHY = dict(admm="ADMM's, which runs only with --no-consensus-halo (without --consensus-averaging)",
                 weighting="the averaging's weights, read only where the copies are averaged",
                 hold="it holds the owners' copies, only when averaging by owner",
                 start="it starts the rounds of shared copies, which a halo does not have",
                 lr_decay="it decays the lrs from the consensus start, which a halo does not have")
CHOSEN_BY = {"asked": "", "one block": " (one block: nothing is shared)", "photos": " (chosen from the photos)",
             "checkpoint": " (the method of the checkpoint --resume continues)"}


def _inert_options(chosen: ConsensusConfig) -> dict[str, str]:
    """``{option field: INERT_WHY key}``: the consensus options ``chosen`` never reads."""
    inert = {n: "admm" for n in ("rho", "over_relaxation", "balance_mu", "balance_tau")
             if chosen.halo or chosen.averaging}
    if not chosen.averaging:
        inert["weighting"] = "weighting"
    if chosen.hold and Weighting(chosen.weighting) is not Weighting.OWNER:
        inert["hold"] = "hold"
    if chosen.halo:
        inert.update(start="start", lr_decay="lr_decay")
    return inert


def _refuse_inert_options(asked: ConsensusConfig, chosen: ConsensusConfig, why: str) -> None:
    """``TesseraError`` naming the consensus options given (not their defaults) that the
    ``chosen`` method (chosen as ``why`` says) never reads, and why."""
    default = ConsensusConfig()
    inert = _inert_options(chosen)
    given = [n for n in inert if getattr(asked, n) != getattr(default, n)]
    if not given:
        return
    method = "a halo" if chosen.halo else "averaging" if chosen.averaging else "ADMM"
    reasons = "; ".join(dict.fromkeys(INERT_WHY[inert[n]] for n in given))
    names = ", ".join("--consensus-" + n.replace("_", "-") for n in given)
    fix = "leave it out" if why in ("checkpoint", "one block") else "leave it out or choose a method that reads it"
    raise TesseraError(f"{names}: not read by {method}{CHOSEN_BY[why]}: {reasons}; {fix}")


def _say_consensus(cfg: BlockwiseConfig, shares: np.ndarray) -> None:
    """One stderr line: the consensus ``resolve_consensus`` chose for ``cfg`` from the
    blocks' ``shares`` of points seen beyond their enlarged boxes, and how to choose the other."""
    seen = (f"the blocks' photos see {shares.min():.0%}-{shares.max():.0%} of their sparse points beyond their "
            f"enlarged boxes (median {np.median(shares):.0%}; a halo from {AUTO_HALO_SHARE:.0%})")
    if cfg.consensus.halo:
        how = f"a halo, {seen}; --no-consensus-halo for shared copies"
    else:
        start = consensus_start(cfg)
        when = "from the start" if start == 0 else f"from step {start}"
        how = f"averaging by {Weighting(cfg.consensus.weighting).value} {when}, {seen}; --consensus-halo for a halo"
    print(f"blockwise consensus: {how}", file=sys.stderr, flush=True)


def _saved_method(cfg: BlockwiseConfig) -> tuple[bool, bool] | None:
    """(halo, averaging) of the checkpoint a ``--resume`` continues (rank 0's consensus
    state), None when not resuming or when it does not say."""
    path = _rank0_consensus(cfg)
    if not (cfg.train.resume and path.is_file()):
        return None
    saved = torch.load(path, weights_only=False)["consensus"].get("config")
    return None if saved is None else (bool(saved.get("halo", False)), bool(saved["averaging"]))


def consensus_settings(cfg: BlockwiseConfig) -> ConsensusConfig:
    """``cfg.consensus`` as it acts: one block (``--workers`` alone) has no halo to keep."""
    return dataclasses.replace(cfg.consensus, halo=False) if cfg.blocks == 1 else cfg.consensus


def consensus_start(cfg: BlockwiseConfig) -> int:
    """The first consensus step: ``--consensus-start``, or by the method (averaging from the
    first steps; ADMM when densification stops, as the trainer clamps it to the run)."""
    if cfg.consensus.start >= 0:
        return cfg.consensus.start
    return 0 if cfg.consensus.averaging else min(cfg.train.densify.refine_stop, cfg.train.steps - 1)


def worker(rank: int, world: int, cfg: BlockwiseConfig, init_method: str | None, claim: bool = False) -> None:
    """Train this rank's blocks (b ≡ rank mod world) with consensus; rank 0 merges.
    ``claim``: rank 0 claims the output folder (``claim_output``) before any rank writes."""
    distributed = world > 1
    with peers_reported("blockwise training", lambda: _resume_hint(cfg, rank), cfg.train.out), \
            _process_group(distributed, rank, world, init_method, cfg.timeout_s):
        if distributed:
            _refuse_other_commands(cfg)
        with _claimed(cfg, rank, distributed, claim):
            _work(rank, world, cfg, distributed)


@contextlib.contextmanager
def _process_group(distributed: bool, rank: int, world: int, init_method: str | None, timeout_s: float):
    """gloo among the ranks for the body of the ``with``, destroyed when it ends, by an error too: a
    group left to the interpreter's exit can abort the process (gloo's worker thread frees the
    last collective's tensors after Python has shut down: SIGABRT in place of the one-line
    error and exit 2; see ``launch.init_gloo``, which makes the destroy join those threads)."""
    if not distributed:
        yield
        return
    init_gloo(rank, world, init_method, timeout_s)
    try:
        yield
    finally:
        dist.destroy_process_group()


PER_MACHINE = ("scene", "out", "init", "threads", "workers", "progress_json", "progress_every")  # may differ


def _options(settings: dict, prefix: str = "") -> dict[str, object]:
    """``to_jsonable(BlockwiseConfig)`` flattened to its command-line options (``train.densify.
    refine_stop`` -> ``--densify-refine-stop``), less ``PER_MACHINE``."""
    out = {}
    for k, v in settings.items():
        if isinstance(v, dict):
            out.update(_options(v, "" if k == "train" and not prefix else f"{prefix}{k}-"))
        elif k not in PER_MACHINE:
            out["--" + (prefix + k).replace("_", "-")] = v
    return out


def _refuse_other_commands(cfg: BlockwiseConfig) -> None:
    """Every rank (torchrun: every launcher) must run the same settings, or the ranks would
    wait for each other at different collectives: refused on every rank, naming them. Paths,
    threads and progress output may differ by machine."""
    mine = _options(to_jsonable(cfg))
    every = [None] * dist.get_world_size()
    dist.all_gather_object(every, mine)
    differ = sorted({k for e in every for k in {*e, *mine} if e.get(k) != mine.get(k)})
    if differ:
        shown = "; ".join(f"{k} " + ", ".join(f"{e.get(k)} on rank {r}" for r, e in enumerate(every))
                          for k in differ[:3])
        raise TesseraError(f"the ranks were given different settings ({shown}); start every launcher with the "
                           "same command", cfg.train.out)


def _resume_hint(cfg: BlockwiseConfig, rank: int) -> str:
    """What a rank that lost its peers tells the user: the step its checkpoints hold."""
    steps = _generations(Path(cfg.train.out) / "blocks" / f"consensus_rank{rank}.pt")
    if not steps:
        return "no checkpoint was written yet: start every launcher again with the same command"
    return (f"the checkpoints of step {max(steps)}/{cfg.train.steps} are kept: start every launcher again "
            "with the same command and --resume")


@contextlib.contextmanager
def _claimed(cfg: BlockwiseConfig, rank: int, distributed: bool, claim: bool):
    """Rank 0 claims the output (when asked); every rank learns whether that worked."""
    held, error = None, None
    if claim and rank == 0:
        try:
            held = claim_output(cfg.train.out, "train", [cfg.train.scene])
        except TesseraError as e:
            error = e
    if claim and distributed:
        flag = torch.tensor([0 if error is None else 1])
        dist.broadcast(flag, 0)
        if flag.item() and error is None:
            raise TesseraError("rank 0 could not claim the output folder (its message says why)", cfg.train.out)
    if error is not None:
        raise error
    with held or contextlib.nullcontext():
        yield


def _work(rank: int, world: int, cfg: BlockwiseConfig, distributed: bool) -> None:
    threads = cfg.train.threads or max(1, (os.cpu_count() or 1) // world)  # share the cores among workers
    torch.set_num_threads(threads)
    from ..splat.kernels import set_threads

    set_threads(threads)
    scene = read_scene(cfg.train.scene)
    train_frames, test_frames = split_train_test(scene, cfg.train.test_every)
    plan = make_plan(cfg, scene, train_frames)
    if cfg.train.resume:
        _refuse_other_world(cfg, world)
    elif rank == 0:
        _remove_other_ranks(cfg, world)
    mine = [b for b in range(len(plan.blocks)) if b % world == rank]
    duals: dict[int, BlockDual] = {}
    consensus: Consensus | None = None

    def hooks(b: int) -> TrainHooks:  # the penalty reads this block's dual and ρ at each step
        decay_from = consensus_start(cfg) if plan.n_shared > 0 else None
        held = _held_rows(cfg, plan, b, duals)
        if plan.halo_boxes is not None:
            held = lambda step: halo.held_rows(trainers[b])  # noqa: E731
        return TrainHooks(extra_loss=lambda params: duals[b].penalty(params, consensus.rho),
                          decay_from=decay_from, decay_to=cfg.consensus.lr_decay, held_rows=held)

    trainers = {b: block_trainer(cfg, scene, train_frames, plan, b, hooks(b)) for b in mine}
    duals.update({b: _dual(t, None) for b, t in trainers.items()})
    width = shared_width(next(iter(trainers.values())).params)
    consensus = Consensus(consensus_settings(cfg), plan.n_shared, width, distributed, consensus_start(cfg))
    agreement = (PoseAgreement([blk.cameras for blk in plan.blocks], trainers, len(train_frames), distributed)
                 if cfg.train.refine_poses else None)
    state_path = Path(cfg.train.out) / "blocks" / f"consensus_rank{rank}.pt"
    if cfg.train.resume:
        _restore(trainers, duals, consensus, state_path)
    step = min(t.step_count for t in trainers.values())
    snaps = Snapshots(cfg.train.out, cfg.train.snapshot_every, step) if rank == 0 else None

    def snapshot(step: int) -> None:
        if cfg.train.snapshot_every and step % cfg.train.snapshot_every == 0:
            _snapshot(cfg, plan, trainers, consensus, rank, snaps, step, _gauge_now(train_frames, agreement))

    _train_loop(cfg, plan, trainers, duals, consensus, state_path, rank, agreement, snapshot)
    gauge = None if agreement is None else _refined_cameras(cfg, scene, train_frames, test_frames, agreement, rank)
    _write_block_parts(cfg, plan, trainers, consensus, rank, gauge)
    if distributed:
        dist.barrier()
    if rank == 0:
        merge(cfg, plan)


def _refined_cameras(cfg, scene, train_frames, test_frames, agreement: PoseAgreement, rank: int) -> np.ndarray:
    """Every rank: the gauge (initial_from_trained [4, 4]) of the agreed refined cameras;
    rank 0 also writes them (``OUT/cameras``, ``OUT/poses.json``), as the single trainer does."""
    from ..splat.data import scene_extent
    from ..splat.poses import gauge_to_initial
    from ..splat.refined import write_refined

    initial = np.stack([f.camera.cam_from_world for f in train_frames]).astype(np.float64)
    refined = agreement.refined(initial)
    if rank != 0:
        return gauge_to_initial(refined, initial)[1]
    points = None if scene.points is None else (scene.points, scene.colors)
    return write_refined(Path(cfg.train.out), train_frames, test_frames, refined, agreement.focal_scale(),
                         scene_extent([f.camera for f in train_frames]), points)


def _gauge_now(train_frames, agreement: PoseAgreement | None) -> np.ndarray | None:
    """With pose refinement, the gauge (initial_from_trained [4, 4]) of the cameras now."""
    if agreement is None:
        return None
    from ..splat.poses import gauge_to_initial

    initial = np.stack([f.camera.cam_from_world for f in train_frames]).astype(np.float64)
    return gauge_to_initial(agreement.refined(initial), initial)[1]


def _snapshot(cfg, plan: Plan, trainers, consensus: Consensus, rank: int, snaps: Snapshots | None, step: int,
              gauge: np.ndarray | None) -> None:
    """``--snapshot-every``: every rank writes its blocks' parts as they are at ``step``, then
    rank 0 merges them into ``OUT/snapshots/step_N.ply`` (its clock read before any write)."""
    wall = snaps.elapsed() if snaps is not None else 0.0
    _write_block_parts(cfg, plan, trainers, consensus, rank, gauge, prefix="snapshot_")
    if consensus.distributed:
        dist.barrier()  # every part written before rank 0 reads them
    if rank == 0:
        merge(cfg, plan, prefix="snapshot_", dest=snaps.path(step))
        snaps.record(step, wall)


def _train_loop(cfg, plan, trainers, duals, consensus, state_path, rank, agreement=None, snapshot=None):
    start = consensus_start(cfg)
    step = min(t.step_count for t in trainers.values())
    with stop_requests() as stopped:
        while step < cfg.train.steps:
            for b, t in trainers.items():
                _dual(t, duals[b])
                t.step()
            step += 1
            if agreement is not None and step >= cfg.train.pose.start and (
                    step % cfg.consensus.interval == 0 or step == cfg.train.steps):
                agreement.agree()  # cameras shared by blocks: one pose
            _after_step(cfg, plan, trainers, duals, consensus, state_path, rank, step, start)
            if snapshot is not None:
                snapshot(step)
            if step < cfg.train.steps and _any_rank(stopped(), consensus.distributed):
                _checkpoint(trainers, duals, consensus, state_path)  # every rank, at the same step
                if consensus.distributed:
                    dist.barrier()  # all checkpoints written before any rank exits
                raise Interrupted(f"stopped at step {step}/{cfg.train.steps}, checkpoints saved: the same "
                                  "command with --resume continues exactly", cfg.train.out)


def _any_rank(flag: bool, distributed: bool) -> bool:
    """Whether any rank asks to stop (one all-reduce of a byte when distributed)."""
    if not distributed:
        return flag
    t = torch.tensor([int(flag)], dtype=torch.uint8)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def _after_step(cfg, plan, trainers, duals, consensus, state_path, rank, step, start):
    """Consensus round, checkpoint and progress on their schedules."""
    last = step == cfg.train.steps  # a round at the last step too: the merge writes z
    if plan.halo_boxes is not None and (step % cfg.consensus.interval == 0 or last):
        rec = halo.exchange(plan.part, plan.halo_boxes, trainers, consensus.distributed)
        consensus.exchanges.append(dict(step=step, sent_bytes=rec["sent_bytes"], gather_s=rec["gather_s"],
                                        local_s=rec["local_s"], local_blocks=len(trainers)))
        if rank == 0 and cfg.train.progress_json:
            print(json.dumps(dict(halo=dict(step=step, blocks=rec["blocks"]))), flush=True)
    if plan_has_consensus(consensus) and step >= start and ((step - start) % cfg.consensus.interval == 0 or last):
        for b, t in trainers.items():
            _dual(t, duals[b])
            if cfg.consensus.averaging:
                duals[b].weight = _copy_weights(cfg.consensus.weighting, plan, b, t, duals[b])
        rec = consensus.round(step, duals, {b: t.params for b, t in trainers.items()})
        if rank == 0 and cfg.train.progress_json:
            print(json.dumps(dict(consensus=rec)), flush=True)
    if step % cfg.train.checkpoint_every == 0 or step == cfg.train.steps:
        _checkpoint(trainers, duals, consensus, state_path)
    if rank == 0 and cfg.train.progress_json and (step % cfg.train.progress_every == 0 or step == cfg.train.steps):
        recs: list[StepRecord] = [t.log[-1] for t in trainers.values()]
        print(json.dumps(dict(step=step, total=cfg.train.steps, loss=float(np.mean([r.loss for r in recs])),
                              psnr=float(np.mean([r.psnr for r in recs])),
                              gaussians=int(sum(r.gaussians for r in recs)))), flush=True)


def _copy_weights(weighting: Weighting, plan: Plan, b: int, trainer: Trainer, dual: BlockDual) -> torch.Tensor | None:
    """``[S_k]`` weights of block ``b``'s copies in the averaged z (None: equal). ``owner``:
    1 where ``b``'s own box holds the Gaussian's initial point, else 0 (1 where no block's
    does: those are averaged)."""
    weighting = Weighting(weighting)
    if weighting is Weighting.VIEWS:
        return _views_seeing(trainer, dual.rows)
    if weighting is Weighting.OWNER:
        owner = torch.from_numpy(plan.owner_of_shared)[dual.ids]
        return ((owner == b) | (owner < 0)).double()
    return None


def _views_seeing(trainer: Trainer, rows: torch.Tensor) -> torch.Tensor:
    """``[S_k]``: how many of the block's training photos hold each of ``rows``' means in
    front of the camera and inside the image (0.1 added, so that no copy weighs nothing)."""
    means = trainer.params["means"].detach()[rows].double().cpu().numpy()
    seen = np.full(len(rows), 0.1)
    for v in trainer.train_views:
        seen += v.camera.sees(means)
    return torch.from_numpy(seen)


def plan_has_consensus(consensus: Consensus) -> bool:
    return consensus.n_shared > 0


def _checkpoint(trainers, duals, consensus, state_path: Path):
    """Every block's checkpoint and this rank's consensus state, each file's previous version
    kept beside it (``*.prev.pt``). Distributed, the ranks meet first: no rank writes step N
    while another may still die before reaching N. A rank can still die while it writes, so
    some files hold N and others N - interval: ``_restore`` takes the newest step every file
    of every rank holds."""
    if consensus.distributed:
        dist.barrier()
    for t in trainers.values():
        path = Path(t.cfg.out) / "checkpoint.pt"
        _keep_previous(path)
        t.checkpoint(path)
    state = dict(consensus=consensus.state_dict(), step=min(t.step_count for t in trainers.values()),
                 duals={b: dict(z=d.z, u=d.u) for b, d in duals.items()})
    _keep_previous(state_path)
    with atomic_write(state_path) as f:
        torch.save(state, f)


def _refuse_other_consensus(state: dict, cfg: ConsensusConfig, start_step: int, path: Path) -> None:
    if conflicts := resume_conflicts(state, cfg, start_step):
        raise TesseraError("cannot resume: the checkpoint was trained with " + ", ".join(conflicts)
                           + "; use the same settings or a new --out", path)


def _ranks_with_state(cfg: BlockwiseConfig) -> set[int]:
    """The ranks whose consensus state (``consensus_rank{r}[.prev].pt``) is in the output."""
    found = (re.fullmatch(r"consensus_rank(\d+)(\.prev)?\.pt", p.name)
             for p in (Path(cfg.train.out) / "blocks").glob("consensus_rank*.pt"))
    return {int(m.group(1)) for m in found if m}


def _refuse_other_world(cfg: BlockwiseConfig, world: int) -> None:
    """Each rank keeps its own blocks' (b ≡ rank mod world) checkpoints and consensus state:
    a resume needs as many workers as wrote them (a fresh run removes other ranks' states)."""
    wrote = _ranks_with_state(cfg)
    if wrote and max(wrote) + 1 != world:
        n = max(wrote) + 1
        how = f"{n} processes in all" if torchrun() else f"--workers {n}"
        raise TesseraError(f"cannot resume: the checkpoints were written by {n} worker(s), this run has {world}; "
                           f"resume with {how}", Path(cfg.train.out))


def _remove_other_ranks(cfg: BlockwiseConfig, world: int) -> None:
    """A fresh run (rank 0): consensus states of ranks it does not have, left by an earlier
    run with more workers, would make its own resume look like another run's."""
    for r in _ranks_with_state(cfg) - set(range(world)):
        path = Path(cfg.train.out) / "blocks" / f"consensus_rank{r}.pt"
        path.unlink(missing_ok=True)
        _previous(path).unlink(missing_ok=True)


def _check_resumable(cfg: BlockwiseConfig, world: int) -> None:
    """Before any worker starts (and before ``_spawn`` clears the merged model): a resume
    with another number of workers, or whose consensus settings differ from the checkpoint's
    (rank 0's state), is refused here."""
    if not cfg.train.resume:
        return
    _refuse_other_world(cfg, world)
    path = _rank0_consensus(cfg)
    if path.is_file():
        state = torch.load(path, weights_only=False)["consensus"]
        _refuse_other_consensus(state, consensus_settings(cfg), consensus_start(cfg), path)


def _rank0_consensus(cfg: BlockwiseConfig) -> Path:
    """Rank 0's consensus state in the output: the latest, else its previous version."""
    path = Path(cfg.train.out) / "blocks" / "consensus_rank0.pt"
    return path if path.is_file() else _previous(path)


def _keep_previous(path: Path) -> None:
    if path.is_file():
        os.replace(path, _previous(path))


def _previous(path: Path) -> Path:
    return path.with_name(path.stem + ".prev.pt")


def _generations(path: Path) -> dict[int, Path]:
    """The checkpoint files of ``path`` (the latest and the previous one) by their step."""
    out = {}
    for f in (path, _previous(path)):
        if f.is_file():
            try:
                # mmap: only the step is read here, the tensors stay on disk until restore
                out[int(torch.load(f, map_location="cpu", weights_only=False, mmap=True)["step"])] = f
            except Exception as e:
                raise TesseraError(f"cannot read checkpoint: {e}", f) from None
    return out


def _common_step(files: list[dict[int, Path]], distributed: bool, where: Path) -> int | None:
    """The newest step that every checkpoint file of every rank holds (None: no checkpoint)."""
    if not any(files):
        mine = None  # this rank has no checkpoint yet
    elif all(files):
        mine = set.intersection(*(set(g) for g in files))
    else:
        mine = set()  # some of this rank's files exist and others not: no common step
    ranks = [mine]
    if distributed:
        ranks = [None] * dist.get_world_size()
        dist.all_gather_object(ranks, mine)
    if all(r is None for r in ranks):
        return None
    common = set.intersection(*[r if r is not None else set() for r in ranks])
    if not common:
        seen = sorted(set().union(*[r or set() for r in ranks]))
        raise TesseraError(f"block checkpoints share no step (they hold steps {seen}); cannot resume", where)
    return max(common)


def _restore(trainers, duals, consensus, state_path: Path):
    """Every block and the consensus state from the newest checkpoint step they all hold."""
    blocks = {b: _generations(Path(t.cfg.out) / "checkpoint.pt") for b, t in trainers.items()}
    states = _generations(state_path)
    step = _common_step([*blocks.values(), states], consensus.distributed, state_path.parent)
    if step is None:
        return
    state = torch.load(states[step], weights_only=False)
    _refuse_other_consensus(state["consensus"], consensus.cfg, consensus.start_step, states[step])
    for b, t in trainers.items():
        t.restore(blocks[b][step])
    consensus.load_state_dict(state["consensus"])
    for b, d in duals.items():
        _dual(trainers[b], d)
        d.z, d.u = state["duals"][b]["z"], state["duals"][b]["u"]


def _write_block_parts(cfg, plan: Plan, trainers, consensus: Consensus, rank: int, gauge: np.ndarray | None,
                       prefix: str = ""):
    """Each block cropped to its original box (shared rows too when no consensus ran; with a
    halo, the rows it trains, each in one block only); rank 0 also writes the shared
    Gaussians from z. ``gauge``: with pose refinement, the Sim3 (initial_from_trained) that
    takes the Gaussians into the initial cameras' frame."""
    used_z = consensus.z_prev is not None
    moved = (lambda g: g) if gauge is None else (lambda g: g.transformed(gauge))  # noqa: E731
    for b, t in trainers.items():
        g = moved(gaussians_from_params(t.params))
        if plan.halo_boxes is not None:  # its trained rows, wherever they are now (the last step exchanged them)
            keep = t.strategy.tags.numpy() != halo.HELD
        else:
            keep = np.ones(len(g), bool)
            if plan.part is not None:
                keep = plan.part.inside(g.means.astype(np.float64), b, enlarged=False)
            if used_z:
                keep &= t.strategy.tags.numpy() < 0
        write_ply(Path(t.cfg.out) / f"{prefix}part.ply", g.subset(keep))
    shared = Path(cfg.train.out) / "blocks" / f"{prefix}shared.ply"
    if rank == 0 and used_z:
        t = next(iter(trainers.values()))
        write_ply(shared, moved(_unflatten(consensus.z_prev.float(), t.params)))
    elif rank == 0:
        shared.unlink(missing_ok=True)  # one left by a run resumed from before its consensus


def _unflatten(z: torch.Tensor, like: dict) -> Gaussians:
    """Shared Gaussians ``[S, P]`` back to parameters shaped as ``like``'s."""
    return gaussians_from_params(unflatten(z, like))


def merge(cfg: BlockwiseConfig, plan: Plan, prefix: str = "", dest: Path | None = None) -> Path:
    """The blocks' parts (and the shared Gaussians from z, if written since this run's
    consensus began) joined into one PLY: ``dest``, by default ``OUT/gaussians.ply``."""
    blocks = Path(cfg.train.out) / "blocks"
    parts = [read_ply(blocks / f"block_{b}" / f"{prefix}part.ply") for b in range(len(plan.blocks))]
    shared = blocks / f"{prefix}shared.ply"
    if shared.is_file():
        parts.append(read_ply(shared))
    cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
    g = Gaussians(cat("means"), cat("quats"), cat("log_scales"), cat("opacity_logits"), cat("sh"))
    dest = Path(cfg.train.out) / "gaussians.ply" if dest is None else Path(dest)
    write_ply(dest, g)
    return dest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def train_blocks(cfg: BlockwiseConfig) -> Path:
    """Run the blockwise trainer: under torchrun in this process, else spawn ``workers``."""
    validate(cfg)
    if Device(cfg.train.device) is not Device.CPU:
        raise TesseraError(f"blockwise training (--blocks/--workers > 1) runs on the CPU only, "
                           f"not --device {cfg.train.device}: use --device cpu")
    check_random_background(cfg.train)  # photos without alpha fail before any output or worker
    if consensus_settings(cfg).halo and (cfg.consensus.averaging or cfg.consensus.hold):
        raise TesseraError("--consensus-averaging and --consensus-hold act on shared copies, which a halo "
                           "(--consensus-halo) does not have: drop one of them")
    if cfg.own_pixels and cfg.train.refine_poses:
        raise TesseraError("--own-pixels with --refine-poses is not supported: the pose steps read whole photos, "
                           "the Gaussians only the block's own pixels; drop one of them")
    cfg = resolve_consensus(cfg)
    launch = torchrun()
    if launch is not None:
        worker(*launch, cfg, "env://", claim=True)
        return Path(cfg.train.out) / "gaussians.ply"
    world = min(cfg.workers, cfg.blocks)
    if world == 1:
        worker(0, 1, cfg, None, claim=True)
        return Path(cfg.train.out) / "gaussians.ply"
    _check_resumable(cfg, world)
    with claim_output(cfg.train.out, "train", [cfg.train.scene]):
        return _spawn(cfg, world)


def _spawn(cfg: BlockwiseConfig, world: int) -> Path:
    import torch.multiprocessing as mp
    from torch.multiprocessing.spawn import ProcessException

    merged = Path(cfg.train.out) / "gaussians.ply"
    merged.unlink(missing_ok=True)  # rank 0 writes it only when training completes
    try:
        with stop_requests():  # Ctrl-C reaches the workers too: they stop together, then we return
            mp.start_processes(_spawned_worker, args=(world, cfg, f"tcp://127.0.0.1:{_free_port()}"),
                               nprocs=world, join=True, start_method="spawn")
    except ProcessException as e:
        raise _worker_failed(cfg, world, e) from None
    if not merged.is_file():
        raise Interrupted("stopped, checkpoints saved: the same command with --resume continues exactly", cfg.train.out)
    return merged


def _spawned_worker(rank: int, world: int, cfg: BlockwiseConfig, init_method: str) -> None:
    """``worker`` in a spawned process: a stop on request ends it quietly (exit 0, so that
    torch does not terminate the others while they write their checkpoints)."""
    try:
        worker(rank, world, cfg, init_method)
    except Interrupted:
        pass


def _worker_failed(cfg: BlockwiseConfig, world: int, e) -> TesseraError:
    blocks = [b for b in range(cfg.blocks) if b % world == e.error_index]
    return TesseraError(f"worker {e.error_index} (blocks {blocks}) failed: {str(e).strip().splitlines()[-1]}; "
                        "rerun with --resume to continue from the last checkpoint", cfg.train.out)
