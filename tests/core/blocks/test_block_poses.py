"""Pose refinement in blockwise training (``--blocks 2 --workers 2 --refine-poses``): each
block refines its own cameras, the cameras two blocks share agree (over gloo), the refined
cameras are nearer the truth than the given ones, and the merged model sits in the initial
cameras' frame: the held-out views (true poses) score better than without refinement."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from core.blocks.config import BlockwiseConfig
from core.blocks.consensus import ConsensusConfig
from core.blocks.train import make_plan, train_blocks
from core.io.scene import read_scene
from core.io.transforms import write_transforms
from core.sfm.poses import compare_poses
from core.splat.data import scene_extent, split_train_test
from core.splat.evaluate import EvalConfig, evaluate_file
from core.splat.poses import PoseConfig, perturb
from core.splat.strategy import DensifyConfig
from core.splat.trainer import TrainConfig
from tests.helpers.splat_scene import make_scene


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """A 30-view aerial strip (48 px) whose training cameras are rotated 2° and moved 0.05."""
    root = tmp_path_factory.mktemp("block_poses")
    src = read_scene(make_scene(root / "true", n_views=30, size=48, points=True, layout="strip"))
    train_f = src.split("train")
    V = perturb(np.stack([f.camera.cam_from_world for f in train_f]), 2.0, 0.05, seed=1)
    frames = [dataclasses.replace(f, camera=dataclasses.replace(f.camera, cam_from_world=v))
              for f, v in zip(train_f, V)] + src.split("test")
    write_transforms(root / "noisy" / "transforms.json", frames)
    shutil.copytree(root / "true" / "sparse", root / "noisy" / "sparse")
    return root / "noisy", {f.name: f.camera.cam_from_world for f in train_f}


def config(scene, out, refine: bool) -> BlockwiseConfig:
    train = TrainConfig(scene=scene, out=out, steps=600, sh_degree=1, sh_every=40, checkpoint_every=300,
                        refine_poses=refine, pose=PoseConfig(start=0, direct_blur=1.0),
                        densify=DensifyConfig(refine_start=10, refine_every=10, refine_stop=60,
                                              reset_every=10 ** 6))
    return BlockwiseConfig(train, blocks=2, workers=2, consensus=ConsensusConfig(interval=10, averaging=True,
                                                                                  halo=False))


def _block_deltas(cfg: BlockwiseConfig, scene) -> dict[int, dict[int, np.ndarray]]:
    """{block: {training camera: correction [6], translation in world units}} from the
    blocks' checkpoints."""
    train_frames, _ = split_train_test(scene, cfg.train.test_every)
    plan = make_plan(cfg, scene, train_frames)
    out = {}
    for blk in plan.blocks:
        state = torch.load(cfg.train.out / "blocks" / f"block_{blk.index}" / "checkpoint.pt", weights_only=False)
        extent = scene_extent([train_frames[i].camera for i in blk.cameras])
        d = torch.cat([state["poses"]["rot"], state["poses"]["trans"] * extent], 1).double().numpy()
        out[blk.index] = dict(zip(blk.cameras.tolist(), d))
    return out


def test_blocks_refine_their_cameras_and_the_shared_ones_agree(noisy, tmp_path):
    scene, truth = noisy
    cfg = config(scene, tmp_path / "refined", refine=True)
    train_blocks(cfg)
    deltas = _block_deltas(cfg, read_scene(scene))
    shared = set(deltas[0]) & set(deltas[1])
    assert len(shared) >= 2 and set(deltas[0]) != set(deltas[1])
    for c in shared:
        np.testing.assert_allclose(deltas[0][c], deltas[1][c], atol=1e-6)
    assert max(np.abs(d).max() for d in deltas[0].values()) > 1e-3  # they did move

    before = compare_poses({f.name: f.camera.cam_from_world for f in read_scene(scene).split("train")}, truth)
    refined = read_scene(tmp_path / "refined" / "cameras")
    after = compare_poses({f.name: f.camera.cam_from_world for f in refined.split("train")}, truth)
    assert np.median(after["rotation_deg"]) < 0.75 * np.median(before["rotation_deg"]), after
    assert np.median(after["center"]) < 0.75 * np.median(before["center"]), after
    assert len(json.loads((tmp_path / "refined" / "poses.json").read_text())["cameras"]) == len(truth)

    train_blocks(config(scene, tmp_path / "frozen", refine=False))
    score = lambda d: evaluate_file(EvalConfig(scene=scene, gaussians=d / "gaussians.ply"))["psnr"]  # noqa: E731
    assert score(tmp_path / "refined") > score(tmp_path / "frozen") + 0.5
