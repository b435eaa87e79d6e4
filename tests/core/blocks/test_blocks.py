"""Blockwise training: partition, one block = single trainer, 2 gloo processes with
consensus (averaging, ADMM, a halo) against one process, and a killed worker resumed."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from core.blocks.config import BlockwiseConfig
from core.blocks.consensus import ConsensusConfig, Weighting
from core.blocks.partition import partition
from core.blocks.train import block_trainer, make_plan, train_blocks
from core.cameras import Camera, intrinsics
from core.io.ply import read_ply
from core.io.scene import read_scene
from core.splat.data import split_train_test
from core.splat.evaluate import EvalConfig, evaluate_file
from core.splat.strategy import DensifyConfig
from core.splat.trainer import TrainConfig, train
from tests.conftest import ROOT
from tests.helpers.launch import ranks
from tests.helpers.scenes import look_at, ring_cameras
from tests.helpers.splat_scene import make_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    # a miniature aerial strip: each camera sees a part of it, as blocks are meant for
    return make_scene(tmp_path_factory.mktemp("bscene"), n_views=15, size=32, points=True, layout="strip")


def config(scene, out, blocks=1, workers=1, consensus=None, own_pixels=False, **kw):
    base = dict(scene=scene, out=out, steps=120, sh_degree=1, sh_every=40, checkpoint_every=40,
                densify=DensifyConfig(refine_start=10, refine_every=10, refine_stop=60, reset_every=10**6))
    base.update(kw)
    return BlockwiseConfig(TrainConfig(**base), blocks=blocks, workers=workers, own_pixels=own_pixels,
                           consensus=consensus or ConsensusConfig(interval=10))


def test_partition_balances_points_and_overlaps():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-2, 2, 4000), rng.uniform(-1, 1, 4000), rng.normal(0, 0.05, 4000)]
    cams = ring_cameras(12, radius=6.0)
    part = partition(cams, pts, 4, overlap=0.2)
    own = np.stack([part.inside(pts, b, enlarged=False) for b in range(4)])
    big = np.stack([part.inside(pts, b, enlarged=True) for b in range(4)])
    counts = own.sum(1)
    assert own.any(0).all()  # every point in some original box
    assert counts.min() > 0.2 * len(pts) and counts.max() < 0.3 * len(pts)  # balanced
    assert (big.sum(0) >= 2).sum() > 0.05 * len(pts)  # the enlarged boxes overlap
    assert (big >= own).all()
    np.testing.assert_allclose(abs(part.up @ [0, 0, 1.0]), 1.0, atol=0.05)  # ground plane found
    assert all(len(b.cameras) > 0 for b in part.blocks)
    assert [b.points.tolist() for b in part.blocks] == [np.nonzero(m)[0].tolist() for m in big]


def test_cameras_train_the_blocks_their_content_is_in():
    # a long strip of ground points under nadir cameras at x = -3.6 ... 3.6; 2 blocks cut at x = 0:
    # a camera well inside one half sees nothing of the other (old rule: any camera seeing 5 % of a
    # block's points trained it), cameras over the cut train both, and the block it sees most of
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-4, 4, 6000), rng.uniform(-0.5, 0.5, 6000), rng.normal(0, 0.02, 6000)]
    xs = np.linspace(-3.6, 3.6, 13)
    cams = [Camera(64, 48, intrinsics(40.0, 40.0, 32, 24), look_at(np.array([x, 0, 2.0]), np.array([x, 0.01, 0])))
            for x in xs]
    part = partition(cams, pts, 2, overlap=0.1)
    left = int(np.argmin([pts[b.points, 0].mean() for b in part.blocks]))
    own = [set(b.cameras.tolist()) for b in part.blocks]
    centre = int(np.argmin(abs(xs)))
    assert centre in own[0] and centre in own[1]  # x = 0: half of what it sees is in each block
    for i, x in enumerate(xs):
        b = left if x < 0 else 1 - left  # the side its image lies on ...
        if abs(x) > 1.5:  # ... and wholly on one side: the other block does not get it
            assert i in own[b] and i not in own[1 - b], (x, own)
    assert set.union(*own) == set(range(len(cams)))


def test_one_block_equals_the_single_trainer(scene, tmp_path):
    single = train(config(scene, tmp_path / "single", steps=60).train)
    train_blocks(config(scene, tmp_path / "blocks", steps=60, blocks=1, workers=1))
    merged = read_ply(tmp_path / "blocks" / "gaussians.ply")
    np.testing.assert_array_equal(merged.means, single.params["means"].detach().numpy())
    np.testing.assert_array_equal(merged.sh[:, 0], single.params["sh0"].detach().numpy()[:, 0])


def held_out_psnr(scene, ply):
    return evaluate_file(EvalConfig(scene=scene, gaussians=ply, background="white"))["psnr"]


def shared_copies(out: Path, blocks: int) -> list[torch.Tensor]:
    """Each block's copies of the shared Gaussians, ``[S, P]`` ordered by shared id, from its checkpoint."""
    from core.blocks.consensus import flat_shared

    copies = []
    for b in range(blocks):
        state = torch.load(out / "blocks" / f"block_{b}" / "checkpoint.pt", weights_only=False)
        rows = torch.nonzero(state["tags"] >= 0).squeeze(1)
        order = torch.argsort(state["tags"][rows])
        copies.append((state["tags"][rows][order], flat_shared(state["params"], rows[order])))
    return copies


def _seen_share(cameras, points) -> float:
    """Brute force: each point through each camera's K [R | t], counted inside its image."""
    shares = []
    for c in cameras:
        inside = 0
        for p in points:
            x, y, z = c.cam_from_world[:3, :3] @ p + c.cam_from_world[:3, 3]
            u, v = c.K[0, 0] * x / z + c.K[0, 2], c.K[1, 1] * y / z + c.K[1, 2]
            inside += z > 0 and 0 <= u < c.width and 0 <= v < c.height
        shares.append(inside / len(points))
    return float(np.mean(shares))


def test_a_block_steps_its_gaussians_as_far_per_photo_as_one_trainer(scene, tmp_path):
    # Adam moves a Gaussian seen in a share p of the steps about lr / sqrt(p) per step that sees
    # it; a block's photos see a larger share of its points than one trainer's of the scene, so
    # its Gaussian lrs are x sqrt(p_block / p_scene), and its position lr is in the scene's
    # units (x scene extent / block extent); densification and the pose steps keep the block's
    import dataclasses

    def extent(cams):
        centres = np.array([-c.cam_from_world[:3, :3].T @ c.cam_from_world[:3, 3] for c in cams])
        return 1.1 * np.linalg.norm(centres - centres.mean(0), axis=1).max()

    cfg = config(scene, tmp_path, blocks=2)
    sc = read_scene(scene)
    train_f = split_train_test(sc, cfg.train.test_every)[0]
    plan = make_plan(cfg, sc, train_f)
    cams = [f.camera for f in train_f]
    p_scene = _seen_share(cams, sc.points)
    c = cfg.train
    for b, blk in enumerate(plan.blocks):
        own = [cams[i] for i in blk.cameras]
        s = np.sqrt(_seen_share(own, sc.points[blk.points]) / p_scene)
        assert s > 1.1  # the strip: a camera sees a third of it, more of a block
        t = block_trainer(cfg, sc, train_f, plan, b)
        assert t.lr_scale == pytest.approx(s) and t.extent == pytest.approx(extent(own))
        lrs = dict(means=c.lr_means * extent(cams) * s, quats=c.lr_quats * s, log_scales=c.lr_scales * s,
                   opacity_logits=c.lr_opacity * s, sh0=c.lr_sh0 * s, shN=c.lr_shN * s)
        assert set(t.optimizers) == set(lrs)
        for name, lr in lrs.items():  # every Gaussian group, and the position lr's schedule
            assert t.optimizers[name].param_groups[0]["lr"] == pytest.approx(lr), name
        assert t.means_lr(c.steps) == pytest.approx(c.lr_means_final * extent(cams) * s)
        assert t.strategy.extent == pytest.approx(extent(own))
    off = block_trainer(dataclasses.replace(cfg, visibility_lr=False), sc, train_f, plan, 0)
    assert off.lr_scale == 1 and off.means_lr_scale == 1 and off.optimizers["sh0"].param_groups[0]["lr"] == c.lr_sh0
    # the cameras' own steps are not the Gaussians': their lrs are those of the option off
    posed = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, refine_poses=True))
    scaled, plain = (block_trainer(dataclasses.replace(posed, visibility_lr=v), sc, train_f, plan, 0)
                     for v in (True, False))
    assert scaled.poses.base_lrs == plain.poses.base_lrs and scaled.lr_scale > 1.1


def test_adam_moves_a_parameter_seen_in_a_share_p_of_the_steps_about_lr_over_sqrt_p_per_sighting():
    # the premise of visibility_lr_scale, with the trainer's Adam settings (eps 1e-15, fused)
    def per_sighting(every: int, steps: int = 4000) -> float:
        x = torch.nn.Parameter(torch.zeros(1))
        opt = torch.optim.Adam([x], lr=1e-3, eps=1e-15, fused=True)
        for t in range(steps):
            x.grad = torch.ones(1) if t % every == 0 else torch.zeros(1)
            opt.step()
        return -x.item() / (steps / every)
    assert per_sighting(8) / per_sighting(3) == pytest.approx(np.sqrt(8 / 3), rel=0.1)


@pytest.mark.parametrize("given, expected", [(None, 0.9), (0.2, 0.2)])
def test_block_pose_pixels(scene, tmp_path, given, expected):
    # a block's direct pose steps leave out what its render leaves transparent (its box's
    # edge), at 0.9 unless --pose-min-alpha says, and its config records the value used
    from core.splat.poses import PoseConfig

    cfg = config(scene, tmp_path, blocks=2, refine_poses=True, pose=PoseConfig(min_alpha=given))
    sc = read_scene(scene)
    train_f = split_train_test(sc, cfg.train.test_every)[0]
    t = block_trainer(cfg, sc, train_f, make_plan(cfg, sc, train_f), 0)
    assert t.poses.min_alpha == expected and t.cfg.pose.min_alpha == expected


@pytest.mark.parametrize("options, named", [(["--consensus-halo", "--consensus-rho", "0.05"], "--consensus-rho"),
                                            (["--consensus-averaging", "--no-consensus-halo",
                                              "--consensus-balance-mu", "5"], "--consensus-balance-mu"),
                                            (["--no-consensus-halo", "--consensus-weighting", "views"],
                                             "--consensus-weighting"),
                                            (["--consensus-halo", "--consensus-lr-decay", "0.3"],
                                             "--consensus-lr-decay"),
                                            (["--consensus-halo", "--consensus-start", "50"], "--consensus-start"),
                                            (["--consensus-hold", "--consensus-weighting", "views"],
                                             "--consensus-hold")])
def test_a_consensus_option_the_method_never_reads_is_a_clean_error(scene, tmp_path, capsys, options, named):
    from core.cli import main

    out = tmp_path / "o"
    assert main(["train", "--scene", str(scene), "--out", str(out), "--steps", "20", "--blocks", "2"] + options) == 2
    err = capsys.readouterr().err
    assert named in err and "not read by" in err and err.count("\n") == 1, err
    assert not out.exists()


def test_the_consensus_options_each_method_reads_are_accepted(scene, tmp_path):
    from core.blocks.train import resolve_consensus

    for c in (ConsensusConfig(halo=False, averaging=True, weighting=Weighting.VIEWS, start=30, lr_decay=0.3),
              ConsensusConfig(halo=False, averaging=True, hold=True, start=30, lr_decay=0.3),
              ConsensusConfig(halo=False, rho=0.05, over_relaxation=1.2, balance_mu=5, start=30, lr_decay=0.3),
              ConsensusConfig(halo=True, interval=7)):
        assert resolve_consensus(config(scene, tmp_path, blocks=2, consensus=c)).consensus == c


def test_blockwise_refinement_scores_the_held_out_photos_where_its_cameras_put_them(scene, tmp_path, capsys):
    # as the single trainer does: the held-out views at OUT/cameras' poses (turned as the
    # training cameras turned), not at the poses the scene gave
    from core.cli import main

    out = tmp_path / "o"
    assert main(["train", "--scene", str(scene), "--out", str(out), "--steps", "60", "--blocks", "2",
                 "--refine-poses", "--pose-start", "10", "--sh-degree", "0", "--densify-refine-stop", "30",
                 "--consensus-interval", "10"]) == 0
    report = json.loads((out / "eval" / "report.json").read_text())
    assert report["scene"] == str(out / "cameras")
    again = evaluate_file(EvalConfig(scene=out / "cameras", gaussians=out / "gaussians.ply", out=tmp_path / "e"))
    assert f"held-out PSNR {again['psnr']:.2f} dB" in capsys.readouterr().out


def test_two_workers_gloo_averaging_leaves_one_value_per_shared_gaussian(scene, tmp_path):
    # consensus by averaging (--consensus-averaging: rounds from the first steps, while the
    # blocks densify) over gloo: when training ends, the two workers' copies of every Gaussian
    # both blocks hold are one value, and it is the merged one (with --own-pixels: each block
    # learns from the pixels of its own box)
    avg = ConsensusConfig(interval=10, averaging=True, halo=False)
    cfg = config(scene, tmp_path / "two", steps=240, blocks=2, workers=2, consensus=avg, own_pixels=True)
    sc = read_scene(scene)
    train_f = split_train_test(sc, cfg.train.test_every)[0]
    plan = make_plan(cfg, sc, train_f)
    masks = [v.mask for b in range(2) for v in block_trainer(cfg, sc, train_f, plan, b).train_views]
    assert any(m is not None and 0 < m.float().mean() < 1 for m in masks)  # some photos show other content
    train_blocks(cfg)
    (ids0, x0), (ids1, x1) = shared_copies(tmp_path / "two", 2)
    both, i0, i1 = np.intersect1d(ids0.numpy(), ids1.numpy(), return_indices=True)
    assert len(both) > 20
    torch.testing.assert_close(x0[i0], x1[i1], rtol=0, atol=1e-6)
    hist = torch.load(tmp_path / "two" / "blocks" / "consensus_rank0.pt", weights_only=False)["consensus"]["history"]
    assert [h["step"] for h in hist] == list(range(10, 241, 10))  # from step 10, densification included
    merged = read_ply(tmp_path / "two" / "gaussians.ply")
    means0 = x0[i0, :3].numpy()
    dist = np.linalg.norm(merged.means[None, :, :] - means0[:, None, :], axis=-1).min(axis=1)
    assert dist.max() < 1e-5  # the agreed value is the one written
    single = train(config(scene, tmp_path / "one", steps=240).train)
    p_blocks = held_out_psnr(scene, tmp_path / "two" / "gaussians.ply")
    p_single = held_out_psnr(scene, tmp_path / "one" / "gaussians.ply")
    assert p_blocks > p_single - 0.5, (p_blocks, p_single)
    assert single.step_count == 240


@pytest.mark.parametrize("hold", [True, False], ids=["held", "trained"])
def test_between_rounds_a_block_leaves_the_copies_its_neighbour_owns(scene, tmp_path, hold):
    # averaging by owner with --consensus-hold: 5 steps after the round at step 20 (and after
    # densification moved the rows) a block's copies of its neighbour's Gaussians are still
    # what the round set them to, its own copies have trained on; without it both train
    from core.blocks.consensus import flat_shared

    cfg = config(scene, tmp_path, steps=30, blocks=2, checkpoint_every=25,
                 consensus=ConsensusConfig(interval=20, averaging=True, hold=hold, halo=False))
    train_blocks(cfg)
    sc = read_scene(scene)
    plan = make_plan(cfg, sc, split_train_test(sc, cfg.train.test_every)[0])
    state = torch.load(tmp_path / "blocks" / "consensus_rank0.prev.pt", weights_only=False)
    assert state["step"] == 25 and state["consensus"]["history"][-1]["step"] == 20
    for b in range(2):
        block = torch.load(tmp_path / "blocks" / f"block_{b}" / "checkpoint.prev.pt", weights_only=False)
        rows = torch.nonzero(block["tags"] >= 0).squeeze(1)
        owner = torch.from_numpy(plan.owner_of_shared)[block["tags"][rows]]
        others, own = (owner >= 0) & (owner != b), owner == b
        assert block["step"] == 25 and others.sum() > 10 and own.sum() > 10
        assert len(block["tags"]) != len(plan.blocks[b].points)  # densification changed the rows
        x, z = flat_shared(block["params"], rows), state["duals"][b]["z"]
        assert torch.equal(x[others], z[others]) == hold
        assert not torch.equal(x[own], z[own])


def test_two_workers_gloo_halo_trains_each_gaussian_in_one_block_and_the_other_renders_it(scene, tmp_path):
    # a halo (--consensus-halo) over gloo (exchanges at steps 20, 40, 60, densifying to step 59): when
    # training ends each block's trained Gaussians lie in its own box, its held copies are
    # exactly the other block's trained Gaussians inside its halo box (what its photos see),
    # and the merged model is the two blocks' trained Gaussians, each once (as is the
    # snapshot of the last step; the one of step 30, between exchanges, too)
    from core.blocks import halo
    from core.blocks.consensus import flat_shared
    from core.splat.strategy import HELD

    cfg = config(scene, tmp_path, steps=60, blocks=2, workers=2, snapshot_every=30,
                 consensus=ConsensusConfig(interval=20, halo=True))
    train_blocks(cfg)
    sc = read_scene(scene)
    plan = make_plan(cfg, sc, split_train_test(sc, cfg.train.test_every)[0])
    states = [torch.load(tmp_path / "blocks" / f"block_{b}" / "checkpoint.pt", weights_only=False) for b in (0, 1)]

    def rows(st, held: bool):
        return flat_shared(st["params"], torch.nonzero((st["tags"] == HELD) == held).squeeze(1))

    trained = [rows(st, False).numpy() for st in states]
    in_order = lambda x: x[np.lexsort(x.T[::-1])]  # noqa: E731
    for b, st in enumerate(states):
        assert st["step"] == 60 and sum(r["cloned"] + r["split"] for r in st["log"]) > 0  # densified
        assert (plan.part.owner(trained[b][:, :3].astype(np.float64)) == b).all()
        other = trained[1 - b]
        box = plan.halo_boxes[b]
        assert (box[0] <= plan.blocks[b].lo_big).all() and (box[1] >= plan.blocks[b].hi_big).all()
        seen = other[halo.inside(plan.part, box, other[:, :3].astype(np.float64))]
        held = rows(st, True).numpy()
        assert len(held) > 20
        np.testing.assert_array_equal(in_order(held), in_order(seen))
    merged = read_ply(tmp_path / "gaussians.ply")
    both = np.concatenate(trained)
    assert len(merged.means) == len(both)
    np.testing.assert_allclose(in_order(merged.means.astype(np.float32)), in_order(both[:, :3]), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(read_ply(tmp_path / "snapshots" / "step_000060.ply").means, merged.means)
    at_30 = read_ply(tmp_path / "snapshots" / "step_000030.ply")  # each block's trained rows (the log counts them)
    assert len(at_30.means) == sum(st["log"][29]["gaussians"] for st in states)
    # the exchanges' record (benchmarks.blocks' projection): both ranks saw both payloads; at
    # the last, block c sent what block b now holds of it, less what b sent c (moved across
    # the cut: c trains it, b holds it, as it holds c's own), which c's count grew by
    ex = [torch.load(tmp_path / "blocks" / f"consensus_rank{r}.pt", weights_only=False)["consensus"]["exchanges"]
          for r in (0, 1)]
    assert [e["step"] for e in ex[0]] == [20, 40, 60] and [e["sent_bytes"] for e in ex[0]] == [
        e["sent_bytes"] for e in ex[1]]
    row_bytes = trained[0].shape[1] * 4 + 8 + 3 * 8  # float32 values, int64 owner, float64 mean
    for c in (0, 1):
        n, rest = divmod(ex[0][-1]["sent_bytes"][c], row_bytes)
        gained = len(trained[c]) - states[c]["log"][59]["gaussians"]  # moved in less moved out
        assert rest == 0 and n == len(rows(states[1 - c], True)) - gained


def test_the_default_consensus_follows_what_the_photos_see_beyond_each_block(scene, tmp_path, capsys):
    # --consensus-halo left unset: a halo where the median block's photos see at least
    # AUTO_HALO_SHARE of their sparse points beyond its enlarged box, else averaging by owner
    # from the start. On this strip 2 blocks see ~0.2 beyond (averaging), 4 blocks ~0.5 (halo);
    # the shares are checked against a pinhole projection written out here
    from core.blocks import halo
    from core.blocks.train import AUTO_HALO_SHARE, resolve_consensus

    sc = read_scene(scene)
    train_f = split_train_test(sc, 8)[0]
    for blocks, want_halo in ((2, False), (4, True)):
        cfg = config(scene, tmp_path, blocks=blocks, workers=2)
        plan = make_plan(cfg, sc, train_f)
        shares = halo.seen_beyond(plan.part, [f.camera for f in train_f], sc.points)
        for blk, share in zip(plan.blocks, shares):
            seen = np.zeros(len(sc.points), bool)
            for i in blk.cameras:
                c = train_f[i].camera
                X = sc.points @ c.cam_from_world[:3, :3].T + c.cam_from_world[:3, 3]
                uv = (X @ np.asarray(c.K).T)[:, :2] / X[:, 2:]
                seen |= (X[:, 2] > 0) & (uv >= 0).all(1) & (uv[:, 0] < c.width) & (uv[:, 1] < c.height)
            beyond = seen & ~plan.part.in_box(sc.points, blk.lo_big, blk.hi_big)
            assert share == pytest.approx(beyond.sum() / seen.sum())
        assert (np.median(shares) >= AUTO_HALO_SHARE) == want_halo, shares
        chosen = resolve_consensus(cfg).consensus
        assert (chosen.halo, chosen.averaging) == ((True, False) if want_halo else (False, True))
        said = capsys.readouterr().err
        assert said.count("\n") == 1 and ("a halo" if want_halo else "averaging by owner from the start") in said
        resolve_consensus(config(scene, tmp_path, blocks=blocks, workers=2, progress_json=True))
        assert capsys.readouterr().err == ""  # --progress-json: stderr is its reader's
        if not want_halo:  # the line says the averaging it gives
            resolve_consensus(config(scene, tmp_path, blocks=blocks, workers=2, consensus=ConsensusConfig(
                interval=10, start=30, weighting=Weighting.VIEWS)))
            assert "averaging by views from step 30" in capsys.readouterr().err
        for given in (dict(halo=True), dict(halo=False), dict(averaging=True), dict(hold=True)):  # as asked
            asked = resolve_consensus(config(scene, tmp_path, blocks=blocks, workers=2,
                                             consensus=ConsensusConfig(**given))).consensus
            assert asked.halo == given.get("halo", False) and capsys.readouterr().err == ""
            assert asked.averaging == ("halo" not in given)  # hold refines averaging by owner: it asks for it
    # a resume continues the method its checkpoint began with, whatever the photos would say
    from core.blocks.consensus import Consensus

    (tmp_path / "blocks").mkdir()
    for halo_was in (True, False):
        saved = Consensus(ConsensusConfig(halo=halo_was), n_shared=0, width=4, distributed=False, start_step=0)
        torch.save(dict(consensus=saved.state_dict()), tmp_path / "blocks" / "consensus_rank0.pt")
        for blocks in (2, 4):
            resumed = resolve_consensus(config(scene, tmp_path, blocks=blocks, workers=2, resume=True)).consensus
            assert (resumed.halo, resumed.averaging) == (halo_was, False) and capsys.readouterr().err == ""


def test_two_workers_gloo_admm_pulls_the_copies_together(scene, tmp_path):
    # ADMM's penalty (--no-consensus-halo) from the end of densification, with shrinking
    # local steps (its convergence condition; off by default, it costs PSNR): the two workers'
    # copies are pulled together
    admm = ConsensusConfig(interval=10, start=-1, averaging=False, rho=0.05, lr_decay=0.3, halo=False)
    cfg = config(scene, tmp_path / "two", steps=240, blocks=2, workers=2, consensus=admm)
    train_blocks(cfg)
    hist = torch.load(tmp_path / "two" / "blocks" / "consensus_rank0.pt", weights_only=False)["consensus"]["history"]
    primal = [h["primal"] for h in hist]
    assert len(primal) >= 10 and primal[-1] < 0.5 * max(primal[:3]), primal
    single = train(config(scene, tmp_path / "one", steps=240).train)
    p_blocks = held_out_psnr(scene, tmp_path / "two" / "gaussians.ply")
    p_single = held_out_psnr(scene, tmp_path / "one" / "gaussians.ply")
    assert p_blocks > p_single - 0.5, (p_blocks, p_single)
    assert single.step_count == 240


def _children(pid):
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def test_killed_worker_is_reported_and_resume_completes(scene, tmp_path):
    out = tmp_path / "fault"
    args = [sys.executable, "-m", "core", "train", "--scene", str(scene), "--out", str(out), "--steps", "400",
            "--blocks", "2", "--workers", "2", "--sh-degree", "1", "--checkpoint-every", "20",
            "--densify-refine-stop", "60", "--consensus-interval", "10", "--timeout-s", "30"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ckpt = out / "blocks" / "block_1" / "checkpoint.pt"
    deadline = time.time() + 240
    while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
    assert ckpt.exists(), proc.communicate()[1]
    workers = [c for c in _children(proc.pid) if _children(c) == [] or True]
    victims = [c for c in workers if "multiprocessing" in Path(f"/proc/{c}/cmdline").read_text()]
    os.kill(victims[-1], signal.SIGKILL)
    t0 = time.time()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and time.time() - t0 < 90, err[-2000:]
    assert "blocks [" in err and "--resume" in err and "Traceback" not in err
    r = subprocess.run(args + ["--resume"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    for b in (0, 1):
        state = torch.load(out / "blocks" / f"block_{b}" / "checkpoint.pt", weights_only=False)
        assert state["step"] == 400
    assert len(read_ply(out / "gaussians.ply")) > 0


def test_ctrl_c_stops_every_worker_at_one_step_and_resume_equals_an_uninterrupted_run(scene, tmp_path):
    """SIGINT to the process group (as a terminal sends it): every worker checkpoints the same
    step, one line, exit 130; --resume then writes the uninterrupted run's PLY."""
    args = lambda out: [sys.executable, "-m", "core", "train", "--scene", str(scene), "--out", str(out),  # noqa: E731
                        "--steps", "160", "--blocks", "2", "--workers", "2", "--sh-degree", "1",
                        "--checkpoint-every", "1000", "--densify-refine-stop", "60", "--consensus-interval", "10",
                        "--progress-json", "--progress-every", "5"]
    straight = subprocess.run(args(tmp_path / "straight"), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert straight.returncode == 0, straight.stderr[-2000:]
    out = tmp_path / "cut"
    proc = subprocess.Popen(args(out), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    assert proc.stdout.readline().startswith('{"step"')
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert proc.returncode == 130 and len(lines) == 1 and "--resume" in lines[0], err[-2000:]
    steps = {torch.load(out / "blocks" / f"block_{b}" / "checkpoint.pt", weights_only=False)["step"] for b in (0, 1)}
    assert len(steps) == 1 and 0 < steps.pop() < 160
    r = subprocess.run(args(out) + ["--resume"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "gaussians.ply").read_bytes() == (tmp_path / "straight" / "gaussians.ply").read_bytes()


@pytest.mark.parametrize("method", [["--consensus-halo"], ["--no-consensus-halo"],
                                    ["--no-consensus-halo", "--consensus-averaging"]],
                         ids=["halo", "admm", "averaging"])
def test_resume_after_a_checkpoint_cut_midway_takes_the_step_every_block_holds(scene, tmp_path, method):
    """A machine lost while writing step N leaves some block files at N and others at the
    step before: --resume takes the newest step every file holds (the previous versions are
    kept) and ends with the uninterrupted run's PLY. With a halo (checkpoints
    every 15 steps, exchanges every 10) the resume starts between exchanges, from the held
    rows the checkpoint holds; with ADMM (rounds from step 40) it restarts mid-consensus
    (duals, ρ, z). A resume of averaging without it or with a halo (on one launcher, or on one
    of two torchrun ranks) or with another number of workers is refused."""
    import shutil

    every = 15 if "--consensus-halo" in method else 20
    args = lambda out: [sys.executable, "-m", "core", "train", "--scene", str(scene), "--out", str(out),  # noqa: E731
                        "--steps", "60", "--blocks", "2", "--workers", "2", "--sh-degree", "1",
                        "--checkpoint-every", str(every), "--densify-refine-stop", "40", "--consensus-interval", "10",
                        *method]
    straight = subprocess.run(args(tmp_path / "straight"), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert straight.returncode == 0, straight.stderr[-2000:]
    cut = tmp_path / "cut"
    shutil.copytree(tmp_path / "straight", cut)  # as it stood before its last checkpoint and merge
    (cut / "gaussians.ply").unlink()
    block_1 = cut / "blocks" / "block_1"
    shutil.copy(block_1 / "checkpoint.prev.pt", block_1 / "checkpoint.pt")  # its step-60 write never happened
    steps = {b: torch.load(cut / "blocks" / f"block_{b}" / "checkpoint.pt", weights_only=False)["step"] for b in (0, 1)}
    assert steps == {0: 60, 1: 60 - every}
    if "--consensus-averaging" in method:  # a resume under other settings is refused, nothing changed
        # (the finished model kept)
        folder = tmp_path / "straight"
        files = lambda: {q: q.read_bytes() for q in folder.rglob("*") if q.is_file()}  # noqa: E731
        before = files()
        other = [a for a in args(folder) if a != "--consensus-averaging"] + ["--resume"]
        r = subprocess.run(other, cwd=ROOT, capture_output=True, text=True, timeout=600)  # before spawning
        assert r.returncode == 2 and "cannot resume" in r.stderr and "--consensus-averaging" in r.stderr
        halo = [a for a in args(folder) if a not in method] + ["--consensus-halo", "--resume"]
        r = subprocess.run(halo, cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert r.returncode == 2 and "--no-consensus-halo, --consensus-averaging" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr and "rerun with --resume" not in r.stderr, r.stderr
        r = subprocess.run(args(folder) + ["--resume", "--workers", "1"], cwd=ROOT, capture_output=True, text=True,
                           timeout=600)  # each worker kept its own blocks' state
        assert r.returncode == 2 and "written by 2 worker(s)" in r.stderr and "--workers 2" in r.stderr, r.stderr
        # torchrun: the same changed command on every launcher is refused in the workers ...
        same = args(folder)[3:] + ["--resume"]
        del same[same.index("--workers"):same.index("--workers") + 2]
        changed = [a for a in same if a != "--consensus-averaging"]
        for per_rank, says in (({0: changed, 1: changed}, "cannot resume"),  # ... and different commands
                               ({0: changed}, "--consensus-averaging False on rank 0, True on rank 1")):
            procs = ranks(same, 2, per_rank=per_rank)
            errs = [p.communicate(timeout=600)[1] for p in procs]
            assert [p.returncode for p in procs] == [2, 2], "\n---\n".join(errs)  # a str: pytest shows it whole
            for err in errs:
                assert says in err and "lost contact" not in err and "Traceback" not in err, err
        assert files() == before
    r = subprocess.run(args(cut) + ["--resume"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (cut / "gaussians.ply").read_bytes() == (tmp_path / "straight" / "gaussians.ply").read_bytes()


def test_snapshots_of_two_workers_merge_every_block_at_their_step(scene, tmp_path):
    from core.splat.snapshots import read_times

    out = tmp_path / "snap"
    late = ConsensusConfig(interval=10, start=60, halo=False)  # the step-40 snapshot: each block's own shared copies
    train_blocks(config(scene, out, steps=120, blocks=2, workers=2, snapshot_every=40, consensus=late))
    times = read_times(out)
    assert [t["step"] for t in times] == [40, 80, 120]
    assert np.all(np.diff([t["wall_s"] for t in times]) > 0)
    final, last = read_ply(out / "gaussians.ply"), read_ply(out / "snapshots" / "step_000120.ply")
    np.testing.assert_array_equal(last.means, final.means)
    np.testing.assert_array_equal(last.sh, final.sh)
    early = read_ply(out / "snapshots" / "step_000040.ply")  # before consensus: both blocks' own copies
    assert held_out_psnr(scene, out / "snapshots" / "step_000040.ply") < held_out_psnr(scene, out / "gaussians.ply")
    assert len(early) > 0
