"""Pose refinement in training: se(3) exp, the gauge, learning, outputs, resume, bad input."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from core.cli import main
from core.io.scene import read_scene
from core.io.transforms import write_transforms
from core.sfm.poses import compare_poses
from core.splat.data import split_train_test
from core.splat.poses import PoseConfig, gauge_to_initial, perturb, se3_exp, se3_log
from core.splat.strategy import DensifyConfig
from core.splat.trainer import TrainConfig, Trainer, train
from tests.helpers.splat_scene import make_scene


def test_se3_exp_matches_matrix_exponential():
    rng = np.random.default_rng(0)
    for scale in (1e-9, 1e-3, 0.5, 2.0):
        d = rng.normal(size=6) * scale
        A = np.zeros((4, 4))
        A[:3, :3] = [[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]]
        A[:3, 3] = d[3:]
        ref = torch.linalg.matrix_exp(torch.tensor(A)).numpy()
        np.testing.assert_allclose(se3_exp(torch.tensor(d)).numpy(), ref, atol=1e-12)


def test_gauge_undoes_a_similarity_of_all_cameras():
    """Refined cameras = initial ones seen from a moved, scaled world → gauge gives them back,
    and the returned matrix maps points of the moved world back to the initial one."""
    rng = np.random.default_rng(1)
    initial = perturb(np.tile(np.eye(4), (6, 1, 1)), 30.0, 2.0, seed=3)
    S = np.eye(4)
    S[:3, :3] = 1.7 * se3_exp(torch.tensor([0.3, -0.2, 0.5, 0, 0, 0.0], dtype=torch.float64)).numpy()[:3, :3]
    S[:3, 3] = rng.normal(size=3)
    moved = initial @ np.linalg.inv(S)  # the same cameras in a world moved by S ...
    moved[:, :3, :] *= 1.7  # ... with camera coordinates rescaled to stay rigid
    cams, initial_from_moved = gauge_to_initial(moved, initial)
    np.testing.assert_allclose(cams, initial, atol=1e-9)
    np.testing.assert_allclose(initial_from_moved @ S, np.eye(4), atol=1e-9)


def test_se3_log_inverts_se3_exp():
    x = np.random.default_rng(2).normal(scale=0.6, size=(30, 6))
    x[0], x[1, :3] = 0.0, 1e-7
    np.testing.assert_allclose(se3_log(se3_exp(torch.from_numpy(x)).numpy()), x, atol=1e-12)


def test_gauge_of_cameras_on_a_line_keeps_their_roll():
    """Cameras along one line (an aerial strip, a street): their centres say nothing about a
    turn about that line, so the gauge must come from their orientations too. The whole set
    turned 10° about the line (and each camera jittered by 0.2°) is turned back to < 0.3°."""
    n = 12
    initial = np.tile(np.eye(4), (n, 1, 1))
    initial[:, :3, 3] = -np.stack([np.linspace(-5, 5, n), np.zeros(n), np.full(n, 3.0)], 1)  # centres on x
    S = np.eye(4)
    S[:3, :3] = se3_exp(torch.tensor([np.deg2rad(10.0), 0, 0, 0, 0, 0], dtype=torch.float64)).numpy()[:3, :3]
    moved = perturb(initial @ np.linalg.inv(S), 0.2, 0.0, seed=5)
    cams, _ = gauge_to_initial(moved, initial)
    turned = np.rad2deg(np.arccos(np.clip((np.trace(cams[:, :3, :3] @ np.swapaxes(initial[:, :3, :3], 1, 2),
                                                     axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert np.median(turned) < 0.3, turned


def hemisphere_cameras(n: int = 24) -> np.ndarray:
    """``[n, 4, 4]`` cam_from_world on a hemisphere of radius 4 (OpenCV axes), each looking at
    the origin with its x axis horizontal, as lego's cameras are."""
    rng = np.random.default_rng(7)
    cams = []
    for az, el in zip(rng.uniform(0, 2 * np.pi, n), rng.uniform(0.2, 1.3, n)):
        c = 4 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])  # rows: the camera axes in the world
        V = np.eye(4)
        V[:3, :3], V[:3, 3] = R, -R @ c
        cams.append(V)
    return np.stack(cams)


def test_shared_rotation_sees_a_pitch_every_camera_shares_and_no_similarity():
    """The benchmark's shared error: every camera pitched down 0.3° in its own frame reads as
    (0.3, 0, 0)° though a world-frame mean of the same errors (the cameras face every way) is
    near 0; a similarity of the whole set, or zero-mean jitter, reads as near 0."""
    from benchmarks.poses import shared_rotation

    truth = hemisphere_cameras()
    names = [f"c{i}" for i in range(len(truth))]
    pitch = se3_exp(torch.tensor([np.deg2rad(0.3), 0, 0, 0, 0, 0], dtype=torch.float64)).numpy()
    pitched = pitch @ truth
    np.testing.assert_allclose(shared_rotation(dict(zip(names, pitched)), dict(zip(names, truth))),
                               [0.3, 0, 0], atol=0.01)
    world = np.rad2deg(np.mean([Rotation.from_matrix(np.swapaxes(V[:3, :3], 0, 1) @ pitch[:3, :3] @ V[:3, :3])
                                .as_rotvec() for V in truth], 0))
    assert np.linalg.norm(world) < 0.2, world  # the world frame would miss most of it
    S = np.eye(4)
    S[:3, :3] = 2.0 * se3_exp(torch.tensor([0.4, 0.1, -0.3, 0, 0, 0], dtype=torch.float64)).numpy()[:3, :3]
    S[:3, 3] = [1.0, -2.0, 0.5]
    moved = truth @ np.linalg.inv(S)
    moved[:, :3, :] *= 2.0
    np.testing.assert_allclose(shared_rotation(dict(zip(names, moved)), dict(zip(names, truth))), 0, atol=1e-6)
    jitter = perturb(truth, 1.0, 0.0, seed=4)
    jitter_mean = np.rad2deg(np.mean(se3_log(jitter @ np.linalg.inv(truth))[:, :3], 0))
    np.testing.assert_allclose(shared_rotation(dict(zip(names, jitter)), dict(zip(names, truth))),
                               jitter_mean, atol=0.05)


def test_shared_turn_is_the_turn_every_camera_took_in_its_own_frame():
    """Every camera turned by one T in its own frame, then jittered 0.3°: ``shared_turn``'s
    mean is scipy's quaternion mean of the same turns, and the turn it gives is T's part of
    it (within the jitter's reach, barely shrunk); a similarity of the whole set, once the
    gauge takes it out, is no shared turn; ``turned_in_place`` turns a camera about its centre."""
    from core.splat.poses import shared_turn, turned_in_place

    initial = hemisphere_cameras()
    T = Rotation.from_rotvec(np.deg2rad([0.2, -0.5, 0.3])).as_matrix()
    refined = perturb(turned_in_place(initial, T), 0.3, 0.0, seed=2)
    np.testing.assert_allclose(np.linalg.inv(refined)[:, :3, 3], np.linalg.inv(initial)[:, :3, 3], atol=1e-12)
    rel = refined[:, :3, :3] @ np.swapaxes(initial[:, :3, :3], 1, 2)
    turn, detail = shared_turn(refined, initial)
    np.testing.assert_allclose(detail["mean_deg"], np.rad2deg(Rotation.from_matrix(rel).mean().as_rotvec()), atol=1e-3)
    assert np.rad2deg((Rotation.from_matrix(turn) * Rotation.from_matrix(T).inv()).magnitude()) < 0.15
    assert 0.95 < detail["shrink"] <= 1.0
    np.testing.assert_allclose(np.rad2deg(Rotation.from_matrix(turn).as_rotvec()), detail["turn_deg"], atol=1e-9)
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec([0.3, -0.1, 0.2]).as_matrix()
    S[:3, 3] = [1.0, 2.0, -0.5]
    moved = gauge_to_initial(initial @ np.linalg.inv(S), initial)[0]
    np.testing.assert_allclose(shared_turn(moved, initial)[0], np.eye(3), atol=1e-9)


def test_shared_turn_of_cameras_that_share_nothing_is_shrunk():
    """Each camera corrected by its own 3° (tier a's errors undone, nothing shared): the mean of
    those corrections is noise, and over 20 draws the turn given is nearer none than the
    mean is (James–Stein's shrinkage), while a shared 1° survives the same noise."""
    from core.splat.poses import shared_turn, turned_in_place

    truth = hemisphere_cameras(40)
    sq, sigma = {"mean": [], "turn": []}, []
    for seed in range(20):
        noisy = perturb(truth, 3.0, 0.0, seed=seed)
        turn, detail = shared_turn(truth, noisy)  # the refinement took every camera back to the truth
        sq["mean"].append(np.sum(np.square(detail["mean_deg"])))
        sq["turn"].append(np.sum(np.square(detail["turn_deg"])))
        sigma.append(detail["mean_sigma_deg"])
    assert np.mean(sq["turn"]) < 0.7 * np.mean(sq["mean"]), sq  # 0.59 measured; 1 unshrunk
    assert abs(np.mean(sigma) - 3.0 / np.sqrt(3 * 40)) < 0.02, sigma  # per axis: 3° over three axes, 40 cameras
    shared = Rotation.from_rotvec(np.deg2rad([0.0, 1.0, 0.0])).as_matrix()
    turn, detail = shared_turn(turned_in_place(truth, shared), perturb(truth, 3.0, 0.0, seed=0))
    assert detail["shrink"] > 0.8 and abs(detail["turn_deg"][1] - 1.0) < 0.4, detail


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """A 24-view scene whose training cameras are rotated 2° and moved 3 % of the extent; its
    photos have alpha (their background is the render's, so the direct steps read every pixel)."""
    root = tmp_path_factory.mktemp("poses")
    src = read_scene(make_scene(root / "true", n_views=24, size=48, points=True, alpha=True))
    train_f = [f for f in src.frames if f.split == "train"]
    V = perturb(np.stack([f.camera.cam_from_world for f in train_f]), 2.0, 0.07, seed=1)
    frames = [dataclasses.replace(f, camera=dataclasses.replace(f.camera, cam_from_world=v))
              for f, v in zip(train_f, V)] + src.split("test")
    write_transforms(root / "noisy" / "transforms.json", frames)
    shutil.copytree(root / "true" / "sparse", root / "noisy" / "sparse")  # the points (its cameras are unused)
    return root / "noisy", {f.name: f.camera.cam_from_world for f in train_f}


def config(scene, out, **kw):
    base = dict(scene=scene, out=out, steps=600, init_points=1500, sh_degree=0, checkpoint_every=300,
                refine_poses=True, pose=PoseConfig(start=50), progress_json=True,
                progress_every=10 ** 6, densify=DensifyConfig(refine_start=100, refine_every=100,
                                                              reset_every=10 ** 6, refine_stop=300))
    base.update(kw)
    return TrainConfig(**base)


def test_refinement_reduces_pose_error_and_writes_the_cameras(noisy, tmp_path):
    """Gaussians started at the truth (so the poses are what is wrong): the refined cameras
    are much nearer the true ones, written as a scene, in the initial cameras' frame."""
    from tests.helpers.splat_scene import ground_truth

    scene, truth = noisy
    before = compare_poses({f.name: f.camera.cam_from_world for f in read_scene(scene).split("train")}, truth)
    cfg = config(scene, tmp_path / "out", steps=300, pose=PoseConfig(start=0, direct_blur=1.0))
    t = Trainer(cfg, init=ground_truth())
    while t.step_count < cfg.steps:
        t.step()
    t.save_outputs()
    refined = read_scene(tmp_path / "out" / "cameras")
    assert len(refined.frames) == 24 and len(refined.split("test")) == 5
    np.testing.assert_allclose(refined.points, read_scene(scene).points, atol=1e-5)  # a retrain starts alike
    after = compare_poses({f.name: f.camera.cam_from_world for f in refined.split("train")}, truth)
    assert np.median(after["rotation_deg"]) < 0.55 * np.median(before["rotation_deg"])
    assert np.median(after["center"]) < 0.7 * np.median(before["center"])
    report = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert len(report["cameras"]) == 19 and report["median_rotation_deg"] > 1.0
    # gauge: the refined centres are aligned onto the initial ones (no drift of the whole set)
    init = read_scene(scene)
    c0 = np.array([f.camera.center for f in init.split("train")])
    c1 = np.array([f.camera.center for f in refined.split("train")])
    assert np.linalg.norm((c1 - c0).mean(0)) < 0.01 * np.linalg.norm(c0 - c0.mean(0), axis=1).max()


def test_smooth_features_refine_the_cameras_in_training(noisy, tmp_path, monkeypatch):
    """``--pose-features``: the direct steps align the feature pyramid while the blur is 1 px
    or more (the colour after), and the cameras still come in."""
    from core.splat import poses
    from tests.helpers.splat_scene import ground_truth

    pyramids = []
    plain = poses.smooth_features

    def counted(image, sigma):
        maps = plain(image, sigma)
        pyramids.append(maps.shape[-1])
        return maps

    monkeypatch.setattr(poses, "smooth_features", counted)
    scene, truth = noisy
    before = compare_poses({f.name: f.camera.cam_from_world for f in read_scene(scene).split("train")}, truth)
    cfg = config(scene, tmp_path / "out", steps=300, pose=PoseConfig(start=0, direct_blur=2.0, features=True))
    t = Trainer(cfg, init=ground_truth())
    while t.step_count < cfg.steps:
        t.step()
    assert 5 * len(poses.FEATURE_OCTAVES) in pyramids and 3 in pyramids  # the pyramid early, the colour late
    names = [v.frame.name for v in t.train_views]
    after = compare_poses(dict(zip(names, t.refined_cameras())), truth)
    assert np.median(after["rotation_deg"]) < 0.55 * np.median(before["rotation_deg"])


def test_resume_with_poses_is_exact(noisy, tmp_path):
    scene, _ = noisy
    short = dict(steps=120, checkpoint_every=60, pose=PoseConfig(start=30))
    straight = train(config(scene, tmp_path / "a", **short))
    t = Trainer(config(scene, tmp_path / "b", **short))
    while t.step_count < 60:
        t.step()
    t.checkpoint(tmp_path / "b" / "checkpoint.pt")
    resumed = Trainer(config(scene, tmp_path / "b", **short))
    resumed.restore(tmp_path / "b" / "checkpoint.pt")
    while resumed.step_count < 120:
        resumed.step()
    assert [r.loss for r in straight.log[60:]] == [r.loss for r in resumed.log[60:]]
    for a, b in zip(straight.poses.rot, resumed.poses.rot):
        assert torch.equal(a, b)


def test_prior_holds_each_camera_near_its_start(noisy, tmp_path):
    """``--pose-prior-deg`` / ``--pose-prior-pct``: with a tight prior (0.01°, 0.01 %) the
    cameras stay near where they started, where the same steps without it move them by
    degrees (the scene's cameras are 2° off): the photos' pull is balanced by the prior's."""
    from tests.helpers.splat_scene import ground_truth

    scene, _ = noisy
    moved = {}
    for name, pose in (("free", PoseConfig(start=0)), ("held", PoseConfig(start=0, prior_deg=0.01, prior_pct=0.01))):
        cfg = config(scene, tmp_path / name, steps=120, pose=pose)
        t = Trainer(cfg, init=ground_truth())
        while t.step_count < cfg.steps:
            t.step()
        moved[name] = np.degrees(np.linalg.norm(np.stack([p.detach().numpy() for p in t.poses.rot]), axis=1))
    assert np.median(moved["free"]) > 0.5
    assert moved["held"].max() < 0.1 * np.median(moved["free"]), (moved["held"].max(), np.median(moved["free"]))
    assert np.median(moved["held"]) > 0.01  # held, not frozen: the photos still pull


@pytest.mark.parametrize("alpha, given, expected", [(False, None, 0.9), (True, None, 0.0), (False, 0.3, 0.3)])
def test_pose_pixels_follow_the_photos(tmp_path, alpha, given, expected):
    """The direct step reads every pixel when the photos have alpha (their background is the
    render's); without alpha it leaves out what the render leaves transparent (sky, what the
    model lacks), unless ``--pose-min-alpha`` says."""
    scene = make_scene(tmp_path / "s", n_views=4, size=16, alpha=alpha)
    cfg = config(scene, tmp_path / "o", steps=1, pose=PoseConfig(min_alpha=given))
    t = Trainer(cfg)
    assert t.poses.min_alpha == expected and t.cfg.pose.min_alpha == expected  # the config records it


def test_one_view_is_a_clean_error_and_nothing_is_written(tmp_path, capsys):
    src = read_scene(make_scene(tmp_path / "s", n_views=2, size=16))
    one = tmp_path / "one"
    write_transforms(one / "transforms.json", [dataclasses.replace(src.frames[1], split="train"),
                                               dataclasses.replace(src.frames[0], split="test")])
    assert main(["train", "--scene", str(one), "--out", str(tmp_path / "o"), "--refine-poses", "--steps", "5"]) == 2
    err = capsys.readouterr().err
    assert "--refine-poses needs at least 2 training views" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_test_time_poses_recover_a_moved_held_out_camera(tmp_path):
    """Gaussians at the truth, one held-out camera 2° off: the fitted pose scores higher."""
    from core.splat.evaluate import test_time_cameras
    from core.splat.render import rasterize
    from tests.helpers.splat_scene import ground_truth

    g = ground_truth()
    t = [torch.tensor(getattr(g, k)) for k in ("means", "quats", "log_scales", "opacity_logits", "sh")]
    render = lambda K, V, w, h: rasterize(*t, K, V.float(), w, h, background=torch.ones(3)).rgb  # noqa: E731
    scene = read_scene(make_scene(tmp_path / "s", n_views=5, size=48))
    from core.splat.data import load_views

    v = load_views(scene, 1.0, np.ones(3, np.float32), scene.frames[:1])[0]
    off = perturb(v.camera.cam_from_world[None], 2.0, 0.03, seed=4)[0]
    moved = dataclasses.replace(v, camera=dataclasses.replace(v.camera, cam_from_world=off))
    (fitted,) = test_time_cameras(render, [moved], 4, 2.4)
    err = lambda V: np.abs(np.asarray(V, np.float64) - v.camera.cam_from_world).max()  # noqa: E731
    assert err(fitted.numpy()) < 0.2 * err(off)


def test_eval_fits_a_lone_held_out_camera_as_the_trainer_does(tmp_path):
    """One held-out view, 3° off: ``core eval --refine-test-poses`` fits it in the training
    cameras' units, as the trainer's own score does, so the two agree step for step (a lone
    view has no extent of its own)."""
    from core.io.ply import write_ply
    from core.splat.evaluate import EvalConfig, evaluate_file
    from tests.helpers.splat_scene import ground_truth

    src = read_scene(make_scene(tmp_path / "s", n_views=10, size=48))
    frames = [dataclasses.replace(f, split="train") for f in src.frames]
    off = perturb(frames[3].camera.cam_from_world[None], 3.0, 0.1, seed=1)[0]
    frames[3] = dataclasses.replace(frames[3], split="test", camera=dataclasses.replace(frames[3].camera,
                                                                                        cam_from_world=off))
    write_transforms(tmp_path / "one" / "transforms.json", frames)
    write_ply(tmp_path / "g.ply", ground_truth())
    t = Trainer(config(tmp_path / "one", tmp_path / "o", refine_poses=False, steps=1), init=ground_truth())
    for iters in (1, 2):
        ours = evaluate_file(EvalConfig(scene=tmp_path / "one", gaussians=tmp_path / "g.ply", refine_test_poses=True,
                                        test_pose_iters=iters, out=tmp_path / f"e{iters}"))
        assert abs(ours["psnr_test_pose"] - t.evaluate(test_pose_iters=iters)["psnr"]) < 1e-3
        assert ours["psnr_test_pose"] > ours["psnr"] + 10


@pytest.mark.parametrize("bad, message", [(float("nan"), "non-finite"), (2.0, "not a rotation")])
def test_bad_pose_is_a_clean_error_and_nothing_is_written(tmp_path, capsys, bad, message):
    make_scene(tmp_path / "s", n_views=4, size=16)
    meta = json.loads((tmp_path / "s" / "transforms.json").read_text())
    meta["frames"][1]["transform_matrix"][0][0] = bad
    (tmp_path / "s" / "transforms.json").write_text(json.dumps(meta))
    assert main(["train", "--scene", str(tmp_path / "s"), "--out", str(tmp_path / "o"), "--refine-poses"]) == 2
    err = capsys.readouterr().err
    assert message in err and "transforms.json" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_trainer_scores_held_out_views_in_its_own_frame(noisy, tmp_path):
    """The trained frame drifted by a rigid T (Gaussians moved by T, every training camera
    corrected to see them as before): the trainer's held-out PSNR is unchanged."""
    from scipy.linalg import logm

    from core.splat.model import gaussians_from_params, params_from_gaussians
    from tests.helpers.splat_scene import ground_truth

    scene, _ = noisy
    plain = Trainer(config(scene, tmp_path / "a", refine_poses=False), init=ground_truth())
    t = Trainer(config(scene, tmp_path / "b"), init=ground_truth())
    T = se3_exp(torch.tensor([0.1, -0.2, 0.15, 0.3, -0.1, 0.2], dtype=torch.float64)).numpy()  # moved_from_initial
    for i, v in enumerate(t.train_views):
        V = v.camera.cam_from_world
        twist = np.real(logm(V @ np.linalg.inv(T) @ np.linalg.inv(V)))  # exp(δ) = V T⁻¹ V⁻¹
        t.poses.rot[i].data = torch.tensor([twist[2, 1], twist[0, 2], twist[1, 0]], dtype=torch.float32)
        t.poses.trans[i].data = torch.tensor(twist[:3, 3] / t.extent, dtype=torch.float32)
    moved = params_from_gaussians(gaussians_from_params(t.params).transformed(T), t.cfg.sh_degree)
    t.params = {n: torch.nn.Parameter(p.data) for n, p in moved.items()}
    assert abs(t.evaluate()["psnr"] - plain.evaluate()["psnr"]) < 0.1


def test_held_out_views_follow_the_turn_every_training_camera_took(tmp_path):
    """Every camera of the capture (held-out ones too) off by one 2° turn in its own frame (a
    biased IMU), the training cameras corrected back to the truth, the Gaussians at the
    truth: the trainer scores the held-out views turned as the training cameras turned
    (near the true cameras' score) and ``OUT/cameras`` gives them those poses (within 0.03°
    of the true ones seen in the written model's frame); as they were given they score far lower."""
    from core.splat.poses import turned_in_place
    from tests.helpers.splat_scene import ground_truth

    true = read_scene(make_scene(tmp_path / "true", n_views=12, size=32))
    bias = Rotation.from_rotvec(np.deg2rad([1.2, -1.4, 0.6]))
    frames = [dataclasses.replace(f, camera=dataclasses.replace(
        f.camera, cam_from_world=turned_in_place(f.camera.cam_from_world, bias.as_matrix()))) for f in true.frames]
    write_transforms(tmp_path / "biased" / "transforms.json", frames)
    plain = Trainer(config(tmp_path / "true", tmp_path / "a", refine_poses=False, steps=1), init=ground_truth())
    t = Trainer(config(tmp_path / "biased", tmp_path / "b", steps=1), init=ground_truth())
    for i in range(len(t.train_views)):  # exp(δ) · (B V) = V: δ = (B⁻¹, 0) for every camera
        t.poses.rot[i].data = torch.tensor(bias.inv().as_rotvec(), dtype=torch.float32)
    truth, given = plain.evaluate()["psnr"], t.evaluate(held_out=False)["psnr"]
    followed = t.evaluate()["psnr"]
    assert followed > 40 and followed > given + 20, (followed, truth, given)  # truth: the same Gaussians, ~60 dB
    t.save_outputs()
    report = json.loads((tmp_path / "b" / "poses.json").read_text())
    # the gauge (nudged by the orientations) takes a little of it as a turn of the world
    np.testing.assert_allclose(report["shared_turn"]["turn_deg"], -np.rad2deg(bias.as_rotvec()), atol=0.15)
    S = np.array(report["gauge_initial_from_refined"])  # the written model is the trained one moved by S
    held_out = {f.name: f.camera.cam_from_world for f in read_scene(tmp_path / "b" / "cameras").split("test")}
    want = {f.name: f.camera.cam_from_world @ np.linalg.inv(S) * [[c], [c], [c], [1]]
            for f in true.split("test") for c in [np.cbrt(np.linalg.det(S[:3, :3]))]}
    assert held_out.keys() == want.keys() and held_out
    for n, V in held_out.items():  # no alignment: the poses themselves
        assert np.rad2deg(Rotation.from_matrix(V[:3, :3] @ want[n][:3, :3].T).magnitude()) < 0.03, n
        np.testing.assert_allclose(np.linalg.inv(V)[:3, 3], np.linalg.inv(want[n])[:3, 3], atol=0.01)  # gauge: 4e-3


def test_refined_cameras_keep_the_principal_point_of_a_corrected_focal(tmp_path):
    """``--pose-focal``: training scales fx and fy only (``CameraPoses.camera``); the cameras
    written for the training and the held-out photos, and those the trainer scores its
    held-out views with, carry that same K."""
    from core.splat.poses import CameraPoses
    from core.splat.refined import write_refined

    src = read_scene(make_scene(tmp_path / "s", n_views=6, size=32))
    poses = CameraPoses(4, PoseConfig(solver="adam", focal=True), 2.0, 10)
    poses.log_focal.data.fill_(float(np.log(1.1)))
    train_f, test_f = src.frames[:4], src.frames[4:]
    V = np.stack([f.camera.cam_from_world for f in train_f])
    write_refined(tmp_path / "out", train_f, test_f, V, poses.focal_scale(), 2.0)
    for f in read_scene(tmp_path / "out" / "cameras").frames:
        K = torch.tensor(src.frames[0].camera.K, dtype=torch.float64)
        want = poses.camera(0, K, torch.eye(4, dtype=torch.float64))[0].detach().numpy()
        np.testing.assert_allclose(f.camera.K, want, rtol=1e-6)
        assert abs(f.camera.K[0, 2] - src.frames[0].camera.K[0, 2]) < 1e-9
    t = Trainer(config(tmp_path / "s", tmp_path / "t", steps=1, pose=PoseConfig(solver="adam", focal=True)))
    t.poses.log_focal.data.fill_(float(np.log(1.1)))  # the trainer scores its held-out views with it too
    assert t.test_views
    for v, seen in zip(t.test_views, t.in_training_frame(t.test_views, held_out=True)):
        K = torch.tensor(v.camera.K, dtype=torch.float64)
        np.testing.assert_allclose(seen.camera.K, t.poses.camera(0, K, torch.eye(4, dtype=torch.float64))[0].detach(),
                                   rtol=1e-6)


@pytest.mark.parametrize("option, message", [(["--pose-focal"], "--pose-solver adam"),
                                             (["--pose-sweep-blur", "2,x"], "--pose-sweep-blur '2,x'"),
                                             (["--pose-solver", "adam", "--pose-prior-deg", "0.1"],
                                              "need --pose-solver direct"),
                                             (["--pose-min-alpha", "1.5"], "--pose-min-alpha"),
                                             (["--pose-prior-pct", "-1"], "--pose-prior-pct")])
def test_bad_pose_options_are_a_clean_error(tmp_path, capsys, option, message):
    make_scene(tmp_path / "s", n_views=4, size=16)
    args = ["train", "--scene", str(tmp_path / "s"), "--out", str(tmp_path / "o"), "--refine-poses"] + option
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_refined_cameras_keep_an_every_nth_split(tmp_path):
    """A scene without a test split (every 8th frame held out, as SfM writes it): the refined
    scene holds out the same views, so a retrain on OUT/cameras never trains on them."""
    src = read_scene(make_scene(tmp_path / "s", n_views=10, size=16))
    plain = tmp_path / "plain"
    write_transforms(plain / "transforms.json", [dataclasses.replace(f, split="train") for f in src.frames])
    t = Trainer(config(plain, tmp_path / "out", steps=5, init_points=200))
    while t.step_count < 5:
        t.step()
    t.save_outputs()
    held_out = [f.name for f in split_train_test(read_scene(plain), 8)[1]]
    assert held_out and [f.name for f in split_train_test(read_scene(tmp_path / "out" / "cameras"), 8)[1]] == held_out
