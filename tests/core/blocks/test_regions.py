"""The pixels a block learns from (``--own-pixels``): tiles labelled from the sparse points
seen nearest the camera, against a hand-built nadir view."""

import numpy as np

from core.blocks.regions import block_tiles, pixel_mask
from core.cameras import Camera, intrinsics
from tests.helpers.scenes import look_at


def nadir_camera() -> Camera:
    """64 × 32 px (4 × 2 tiles), 10 m above the ground plane z = 0, 1 px = 0.1 m on it."""
    K = intrinsics(100.0, 100.0, 32.0, 16.0)
    return Camera(64, 32, K, look_at(np.array([0.0, 0.0, 10.0]), np.zeros(3), up=(0.0, 1.0, 0.0)))


def ground_points(camera: Camera, columns) -> np.ndarray:
    """One ground point at the centre of each tile of the given tile columns (both rows)."""
    pts = []
    for tx in columns:
        for ty in range(2):
            u, v = 16 * tx + 8, 16 * ty + 8
            ray = np.linalg.inv(camera.K) @ np.array([u, v, 1.0])
            world_from_cam = np.linalg.inv(camera.cam_from_world)
            pts.append(world_from_cam[:3, :3] @ (ray * 10.0) + world_from_cam[:3, 3])
    return np.array(pts)


def test_tiles_follow_the_nearest_points_and_gaps_take_their_neighbours_label():
    cam = nadir_camera()
    ground = ground_points(cam, [0, 1, 3])  # tile column 2 has no point
    mine = np.array([True, True, False, False, False, False])  # column 0 is the block's
    tiles = block_tiles(cam, ground, mine)
    assert tiles[:, 0].all() and not tiles[:, 1].any() and not tiles[:, 3].any()
    assert not tiles[:, 2].any()  # empty, beside tiles of others only
    # an empty column beside the block's tiles is the block's
    tiles = block_tiles(cam, ground_points(cam, [0, 3]), np.array([True, True, False, False]))
    assert tiles[:, :2].all() and not tiles[:, 3].any()
    # a roof of another block in front of the block's ground hides it in that tile
    centre = np.array([0.0, 0.0, 10.0])
    roof = centre + 0.5 * (ground_points(cam, [0])[:1] - centre)  # on the ray of tile (0, 0), 5 m up
    pts = np.vstack([ground_points(cam, [0, 1, 3]), roof])
    tiles = block_tiles(cam, pts, np.array([True, True, False, False, False, False, False]))
    assert tiles[1, 0] and not tiles[0, 0]  # the roof's tile (row 0) is no longer the block's


def test_pixel_mask_covers_the_tiles_and_is_none_for_the_whole_view():
    cam = nadir_camera()
    tiles = np.array([[True, False, False, True], [False, False, False, False]])
    mask = pixel_mask(cam, tiles).numpy()
    assert mask.shape == (32, 64) and mask[:16, :16].all() and mask[:16, 48:].all() and mask.sum() == 2 * 256
    assert pixel_mask(cam, np.ones((2, 4), bool)) is None


def test_own_pixels_with_pose_refinement_is_refused(tmp_path):
    import pytest

    from core.blocks.config import BlockwiseConfig
    from core.blocks.train import train_blocks
    from core.errors import TesseraError
    from core.splat.trainer import TrainConfig

    cfg = BlockwiseConfig(TrainConfig(scene=tmp_path / "scene", out=tmp_path / "out", refine_poses=True),
                          blocks=2, workers=2, own_pixels=True)
    with pytest.raises(TesseraError, match="--own-pixels with --refine-poses"):
        train_blocks(cfg)
    assert not (tmp_path / "out").exists()


def test_steps_that_render_the_blocks_tiles_and_their_ring_train_as_whole_renders_under_the_mask(tmp_path):
    """``own_pixels``'s render (the block's tiles and one ring, ``render_tiles``) against the
    whole photo rendered and the loss masked, the reference: the same Gaussians after steps
    with densification. Without the ring the SSIM windows at the mask's edge read background
    and the result differs (the ring is needed)."""
    import dataclasses

    import torch

    from core.blocks.regions import render_tiles
    from core.splat.strategy import DensifyConfig
    from core.splat.trainer import TrainConfig, Trainer
    from tests.helpers.splat_scene import make_scene

    scene = make_scene(tmp_path / "scene", size=56)  # 4 × 4 tiles, the last row and column 8 px
    cfg = TrainConfig(scene=scene, out=tmp_path / "out", init_points=400, sh_degree=0,
                      densify=DensifyConfig(refine_start=3, refine_every=3, refine_stop=9, reset_every=1000))
    tiles = np.zeros((4, 4), bool)
    tiles[1:3, 0:2] = True

    def params_after(render: torch.Tensor | None) -> dict:
        trainer = Trainer(cfg)
        trainer.train_views = [dataclasses.replace(v, mask=pixel_mask(v.camera, tiles), tiles=render)
                               for v in trainer.train_views]
        for _ in range(10):
            trainer.step()
        return {k: v.detach() for k, v in trainer.params.items()}

    whole, ringed, bare = params_after(None), params_after(render_tiles(tiles)), params_after(torch.from_numpy(tiles))
    assert render_tiles(tiles).sum() == 12
    assert whole["means"].shape[0] > 400  # densification ran
    for k in whole:
        torch.testing.assert_close(ringed[k], whole[k], rtol=1e-5, atol=1e-6)
    assert not all(v.shape == whole[k].shape and torch.allclose(v, whole[k], rtol=1e-5, atol=1e-6)
                   for k, v in bare.items())


def test_a_trainer_refining_poses_refuses_views_rendered_in_part(tmp_path):
    """The pose steps read whole photos: views with render tiles and --refine-poses is an error."""
    import dataclasses

    import pytest
    import torch

    from core.errors import TesseraError
    from core.splat.trainer import TrainConfig, Trainer
    from tests.helpers.splat_scene import make_scene

    cfg = TrainConfig(scene=make_scene(tmp_path / "scene", size=32), out=tmp_path / "out", init_points=100)
    views = Trainer(cfg).train_views
    part = [dataclasses.replace(v, tiles=torch.tensor([[True, False], [False, False]])) for v in views]
    Trainer(dataclasses.replace(cfg, refine_poses=True), train_views=views)  # whole views: fine
    with pytest.raises(TesseraError, match="rendered in part"):
        Trainer(dataclasses.replace(cfg, refine_poses=True), train_views=part)


def test_own_pixels_masks_the_blocks_tiles_and_renders_them_with_their_ring():
    import torch

    from core.blocks.regions import own_pixels, render_tiles
    from core.splat.data import View

    cam = nadir_camera()  # 4 × 2 tiles
    view = View("v", cam, torch.zeros(32, 64, 3), None)
    ground = ground_points(cam, [0, 1, 2, 3])
    mine = np.zeros(len(ground), bool)
    mine[:2] = True  # tile column 0 is the block's
    v = own_pixels(view, ground, mine)
    expected = block_tiles(cam, ground, mine)
    assert expected[:, 0].all() and not expected[:, 1:].any()
    assert torch.equal(v.mask, pixel_mask(cam, expected))
    assert torch.equal(v.tiles, render_tiles(expected))
    assert v.tiles[:, :2].all() and not v.tiles[:, 2:].any()  # column 0 and its ring, column 1
    assert own_pixels(view, ground, np.ones(len(ground), bool)) is view  # every tile the block's
