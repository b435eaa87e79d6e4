"""``python -m core sfm`` end to end on real photos, and its handling of bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from core.cli import main
from core.io.scene import read_scene
from core.sfm.poses import compare_poses


def _photos_with_corrupt(herz_photos, tmp_path):
    root, _ = herz_photos
    photos = tmp_path / "photos"
    shutil.copytree(root, photos)
    (photos / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    return photos


def test_cli_writes_a_scene_folder(herz_photos, tmp_path, capsys):
    photos = _photos_with_corrupt(herz_photos, tmp_path)
    out = tmp_path / "scene"
    argv = ["sfm", "--images", str(photos), "--out", str(out), "--threads", "2", "--progress-json", "--single-max", "0"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "registered 8/8 photos, 1 skipped" in captured.out
    records = [json.loads(ln) for ln in captured.out.splitlines() if ln.startswith("{")]
    fractions = [r["fraction"] for r in records]
    assert fractions == sorted(fractions) and fractions[0] == 0 and fractions[-1] == 1.0
    stages = [r["stage"] for r in records]
    assert {"extraction", "matching", "guidance", "clusters", "merge", "output", "done"} <= set(stages)
    ticks = [r["text"] for r in records if r["stage"] == "clusters" and "/" in r["text"]]
    adaptive = json.loads((out / "report.json").read_text())["adaptive"]
    k = len(adaptive["clusters"])
    assert len(ticks) == k + adaptive["retried"] and ticks[k - 1].endswith(f"{k}/{k}"), ticks  # one per cluster
    assert any(r["eta_s"] is not None for r in records)
    assert "warning: skipped broken.jpg: cannot decode" in captured.err
    report = json.loads((out / "report.json").read_text())
    assert list(report["skipped"]) == ["broken.jpg"] and "cannot decode" in report["skipped"]["broken.jpg"]
    assert {"extraction", "matching", "guidance", "clusters", "merge"} <= set(report["timings_s"])  # adaptive, the default
    scene = read_scene(out)  # transforms.json, undistorted images/ and sparse/0 agree
    assert len(scene.frames) == 8 and len(scene.points) > 100
    assert all(f.image_path.is_file() and not f.camera.has_distortion for f in scene.frames)
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".")] == []  # no leftovers
    est = {f.name: f.camera.cam_from_world for f in scene.frames}
    errors = compare_poses(est, herz_photos[1])
    assert errors["registered"] == 8 and np.max(errors["rotation_deg"]) < 1.0


def test_position_priors_set_the_frame_and_enter_bundle_adjustment(herz_photos, tmp_path, capsys):
    """Priors = true centres + 1 cm noise (metres): the written cameras sit on them after the
    final bundle adjustment with prior terms."""
    root, truth = herz_photos
    rng = np.random.default_rng(0)
    centres = {n: -T[:3, :3].T @ T[:3, 3] for n, T in truth.items()}
    priors = {n: (c + rng.normal(0, 0.01, 3)).tolist() for n, c in centres.items()}
    (tmp_path / "priors.json").write_text(json.dumps(priors))
    out = tmp_path / "scene"
    argv = ["sfm", "--images", str(root), "--out", str(out), "--threads", "2", "--priors",
            str(tmp_path / "priors.json"), "--prior-sigma", "0.01"]
    assert main(argv) == 0
    stats = json.loads((out / "report.json").read_text())["prior_bundle_adjustment"]
    assert stats["applied"] and stats["images_with_priors"] == 8 and stats["prior_residual_median"] < 0.03
    scene = read_scene(out)
    errors = [np.linalg.norm(-f.camera.cam_from_world[:3, :3].T @ f.camera.cam_from_world[:3, 3] - centres[f.name])
              for f in scene.frames]
    assert len(errors) == 8 and np.median(errors) < 0.03  # metres, no alignment: the priors' frame


def _run_error(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err and err.count("\n") == 1
    return err


def test_fewer_than_two_usable_photos(herz_photos, tmp_path, capsys):
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copy(herz_photos[0] / "0000.jpg", photos)
    (photos / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    out = tmp_path / "scene"
    err = _run_error(["sfm", "--images", str(photos), "--out", str(out)], capsys)
    assert "1 usable photos, need at least 2" in err and "broken.png: cannot decode" in err
    assert not out.exists()


def test_priors_naming_unknown_images(herz_photos, tmp_path, capsys):
    priors = tmp_path / "priors.json"
    priors.write_text(json.dumps({"0000.jpg": [0, 0, 0], "nope.jpg": [1, 2, 3]}))
    out = tmp_path / "scene"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    argv = ["sfm", "--images", str(herz_photos[0]), "--out", str(out), "--priors", str(priors)]
    err = _run_error(argv, capsys)
    assert "unknown images (nope.jpg)" in err and str(priors) in err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]  # the old folder is untouched


@pytest.mark.parametrize("content, message",
                         [("{", "not valid JSON"), ('{"0000.jpg": [1, 2]}', "three finite")])
def test_bad_priors_file(herz_photos, tmp_path, capsys, content, message):
    priors = tmp_path / "priors.json"
    priors.write_text(content)
    argv = ["sfm", "--images", str(herz_photos[0]), "--out", str(tmp_path / "o"), "--priors", str(priors)]
    err = _run_error(argv, capsys)
    assert message in err


def test_missing_image_folder(tmp_path, capsys):
    err = _run_error(["sfm", "--images", str(tmp_path / "none"), "--out", str(tmp_path / "o")], capsys)
    assert "image folder does not exist" in err


def test_mapping_failure_leaves_nothing(tmp_path, capsys):
    """Two unrelated noise images: features but no verified pairs, so no model."""
    from PIL import Image

    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(0)
    for i in range(2):
        Image.fromarray(rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(photos / f"{i}.png")
    out = tmp_path / "scene"
    err = _run_error(["sfm", "--images", str(photos), "--out", str(out), "--threads", "2"], capsys)
    assert "registered no model" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["photos"]


def test_cli_global_without_undistortion(herz_photos, tmp_path):
    out = tmp_path / "scene"
    argv = ["sfm", "--images", str(herz_photos[0]), "--out", str(out), "--threads", "2", "--method", "global",
            "--no-undistort", "--camera-model", "OPENCV"]
    assert main(argv) == 0
    scene = read_scene(out)
    assert len(scene.frames) == 8
    for f in scene.frames:  # the photos themselves, with the model's (distorted) camera
        assert f.image_path.read_bytes() == (herz_photos[0] / f.name).read_bytes()
    assert json.loads((out / "report.json").read_text())["method"] == "global"


def test_photo_names_with_spaces_quotes_and_non_ascii_register_like_plain_names(herz_photos, tmp_path, capsys):
    root, truth = herz_photos
    photos = tmp_path / "odd names"
    photos.mkdir()
    odd = ["a photo.jpg", "it's here.jpg", 'say "cheese".jpg', "Herz–Jesu é.jpg", "tab\there.jpg",
           "x  y.jpg", "plain.jpg", "日本.jpg"]
    renamed = {}
    for name, new in zip(sorted(truth), odd):
        shutil.copy2(root / name, photos / new)
        renamed[new] = truth[name]
    out = tmp_path / "scene"
    assert main(["sfm", "--images", str(photos), "--out", str(out), "--threads", "2"]) == 0
    assert "registered 8/8 photos" in capsys.readouterr().out
    scene = read_scene(out)
    errors = compare_poses({f.name: f.camera.cam_from_world for f in scene.frames}, renamed)
    assert errors["registered"] == 8 and np.max(errors["rotation_deg"]) < 1.0


def test_colmap_logs_go_into_the_output_not_the_temp_folder(herz_photos, tmp_path):
    import subprocess
    import sys
    import tempfile

    from tests.conftest import ROOT

    root, _ = herz_photos
    out = tmp_path / "scene"
    p = subprocess.Popen([sys.executable, "-m", "core", "sfm", "--images", str(root), "--out", str(out),
                          "--threads", "2"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    # pycolmap's bundle_adjustment switches glog's stderr copy on as it starts: its banner (2
    # lines) still shows; every other COLMAP line goes to the log file only
    assert len(err.splitlines()) <= 2, err
    logs = list((out / "logs").iterdir())
    assert logs and any(".log.INFO." in f.name and f.stat().st_size > 0 for f in logs)
    assert not [f for f in Path(tempfile.gettempdir()).glob(f"*.log.*.{p.pid}")]


def test_images_option_pointing_at_a_file(tmp_path, capsys):
    f = tmp_path / "photo.jpg"
    f.write_bytes(b"x")
    err = _run_error(["sfm", "--images", str(f), "--out", str(tmp_path / "o")], capsys)
    assert "must be a folder of photos, this is a file" in err and not (tmp_path / "o").exists()


def test_shuffled_photos_without_priors_pair_by_retrieval_and_left_out_photos_are_reported(
        herz_photos, tmp_path, capsys):
    """No priors, names shuffled, no exhaustive or sequential pairs: retrieval alone pairs the
    8 Herz-Jesus photos; 3 unrelated photos are left out, named with the cause, and
    --min-registered 0.9 makes that exit status 2 with the scene of the 8 written."""
    from PIL import Image, ImageFilter

    root, truth = herz_photos
    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(0)
    names = {}
    for k, name in zip(rng.permutation(len(truth)), sorted(truth)):
        names[f"img_{k:02d}.jpg"] = name
        shutil.copy2(root / name, photos / f"img_{k:02d}.jpg")
    for k in range(3):  # textured, but nothing like the church or each other
        noise = (np.random.default_rng(10 + k).random((213, 320, 3)) * 255).astype(np.uint8)
        Image.fromarray(noise).filter(ImageFilter.GaussianBlur(2)).save(photos / f"other_{k}.jpg")
    out = tmp_path / "scene"
    argv = ["sfm", "--images", str(photos), "--out", str(out), "--threads", "2", "--exhaustive-max", "0",
            "--sequential", "0", "--retrieval", "3", "--min-registered", "0.9"]
    err = _run_error(argv, capsys)
    assert "registered 8/11 photos, below --min-registered 0.9" in err
    assert "only 8/11 photos registered: 3 have no verified pair" in err, err
    report = json.loads((out / "report.json").read_text())
    assert report["pairs"]["strategy"] == "sequential+retrieval" and report["pairs"]["matched"] <= 33
    assert report["adaptive_path"].startswith("one incremental model (11 photos")
    assert sorted(report["coverage"]["no_verified_pair"]) == ["other_0.jpg", "other_1.jpg", "other_2.jpg"]
    scene = read_scene(out)
    errors = compare_poses({f.name: f.camera.cam_from_world for f in scene.frames},
                           {new: truth[old] for new, old in names.items()})
    assert errors["registered"] == 8 and np.max(errors["rotation_deg"]) < 1.0
