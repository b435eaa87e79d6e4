"""Import Photos & Reconstruct: SfM as a job, then Blender cameras matching ground truth."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageFilter

import bpy
from core.cameras import cam_from_world_from_opengl, intrinsics_from_blender_lens, BlenderLens
from core.io.transforms import read_transforms
from core.sfm.align import rotation_angles, umeyama
from benchmarks.datasets import downscale_photos, read_strecha_poses
from tests.addon.helpers import addon_module, object_names


@pytest.fixture
def reconstruction(tessera):
    yield from addon_module(tessera, "reconstruction")


@pytest.mark.slow
def test_reconstruct_herz_jesus_cameras_match_ground_truth(reconstruction, shared_data, tmp_path):
    herz = shared_data / "strecha" / "Herz-Jesus-P8"
    photos = tmp_path / "photos"
    downscale_photos(herz / "images", photos, 480)
    noise = (np.random.default_rng(0).random((320, 480, 3)) * 255).astype(np.uint8)
    Image.fromarray(noise).filter(ImageFilter.GaussianBlur(2)).save(photos / "unrelated.jpg")  # left out
    s = bpy.context.scene.tessera_sfm
    s.images_dir, s.out_dir, s.method = str(photos), str(tmp_path / "scene"), "incremental"
    # the operator's loop (execute), recording the progress the panel and status bar show
    job = reconstruction.start(bpy.context)
    seen = []
    while (outcome := reconstruction.tick(bpy.context)).state is reconstruction.jobs.State.RUNNING:
        p = job.progress
        if not seen or seen[-1][1] != p.text:
            seen.append((p.fraction, p.text))
        time.sleep(0.05)
    assert outcome.state is reconstruction.jobs.State.DONE, outcome.message
    assert outcome.warnings and outcome.warnings[0].startswith("only 8/9 photos registered: 1 has no verified pair")
    print("progress recorded:", seen)
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[-1] > 0.5, seen  # rises, never falls
    stages = {t.split(" · ")[0] for f, t in seen if 0 < f < 1}
    assert len(stages) >= 3, seen  # e.g. SIFT features, matching pairs, mapping, writing the scene
    assert any("ETA" in t for _, t in seen), seen
    (coll,) = [c for c in bpy.data.collections if c.name == f"Tessera {Path(s.out_dir).name}"]
    cams = {o.name: o for o in coll.objects if o.type == "CAMERA"}
    assert len(cams) == 8
    truth = read_strecha_poses(herz / "gt_dense_cameras")
    names = sorted(cams)
    est = np.array([cam_from_world_from_opengl(np.array(cams[n].matrix_world)) for n in names])
    gt = np.array([truth[f"{n}.jpg"] for n in names])
    c_est = np.array([-T[:3, :3].T @ T[:3, 3] for T in est])
    c_gt = np.array([-T[:3, :3].T @ T[:3, 3] for T in gt])
    sim = umeyama(c_est, c_gt)  # estimated world → ground-truth world
    assert np.median(np.linalg.norm(sim.apply(c_est) - c_gt, axis=1)) < 0.05 * np.ptp(c_gt, axis=0).max()
    R_gt = np.array([T[:3, :3] for T in gt])  # cam_from_world rotations
    R_est = np.array([T[:3, :3] @ sim.rotation.T for T in est])
    assert np.median(rotation_angles(R_est, R_gt)) < 1.0
    # each camera's lens reproduces the reconstruction's intrinsics
    frames = {f.image_path.stem: f.camera for f in read_transforms(tmp_path / "scene")}
    for n in names:
        d = cams[n].data
        lens = BlenderLens(d.lens, d.sensor_width, d.sensor_height, d.sensor_fit, d.shift_x, d.shift_y)
        K = intrinsics_from_blender_lens(lens, frames[n].width, frames[n].height)
        np.testing.assert_allclose(K[[0, 0, 1], [0, 2, 2]], frames[n].K[[0, 0, 1], [0, 2, 2]], rtol=1e-4, atol=1e-3)
        assert d.background_images[0].image is not None
    points = [o for o in bpy.data.objects if o.type == "MESH" and o.name.endswith("points")]
    assert points and len(points[0].data.vertices) > 100


def test_empty_photo_folder_is_a_clean_error(reconstruction, tmp_path):
    (tmp_path / "empty").mkdir()
    s = bpy.context.scene.tessera_sfm
    s.images_dir, s.out_dir, s.method = str(tmp_path / "empty"), str(tmp_path / "out"), "incremental"
    before = object_names()
    with pytest.raises(RuntimeError, match="0 usable photos, need at least 2"):  # the error report
        bpy.ops.tessera.reconstruct()
    assert object_names() == before and not (tmp_path / "out").exists()


def test_method_menu_lists_every_core_method(tessera):
    from core.sfm.config import Method

    prop = bpy.types.Scene.bl_rna.properties["tessera_sfm"].fixed_type.properties["method"]
    assert sorted(i.identifier for i in prop.enum_items) == sorted(m.value for m in Method)  # hierarchical too
    assert prop.default == "adaptive"
