"""Every bad option stops at parse time: exit 2, one line naming the option, nothing written."""

from __future__ import annotations

import pytest

from core.cli import main
from tests.helpers.splat_scene import make_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return make_scene(tmp_path_factory.mktemp("scene"), n_views=4, size=16)


@pytest.mark.parametrize("verb, option, value, message", [
    ("train", "--downscale", "0", "--downscale must be > 0"),
    ("train", "--downscale", "nan", "--downscale must be a finite number"),
    ("train", "--checkpoint-every", "0", "--checkpoint-every must be >= 1"),
    ("train", "--test-every", "0", "--test-every must be >= 1"),
    ("train", "--lr-means", "nan", "--lr-means must be a finite number"),
    ("train", "--sh-degree", "9", "--sh-degree must be <= 3"),
    ("train", "--steps", "-5", "--steps must be >= 1"),
    ("train", "--steps", "abc", "argument --steps: invalid int value"),
    ("train", "--pose-lr-rot", "inf", "--pose-lr-rot must be a finite number"),
    ("train", "--consensus-rho", "0", "--consensus-rho must be > 0"),
    ("eval", "--downscale", "0", "--downscale must be > 0"),
    ("sfm", "--overlap", "2", "--overlap must be <= 1"),
    ("sfm", "--workers", "0", "--workers must be >= 1"),
])
def test_bad_option(scene, tmp_path, capsys, verb, option, value, message):
    out = tmp_path / "out"
    inputs = {"train": ["--scene", str(scene), "--out", str(out)],
              "eval": ["--scene", str(scene), "--gaussians", str(scene / "none.ply"), "--out", str(out)],
              "sfm": ["--images", str(scene / "images"), "--out", str(out)]}[verb]
    assert main([verb, *inputs, option, value]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not out.exists()


@pytest.mark.parametrize("option", ["--consensus-averaging", "--consensus-hold"])
def test_shared_copy_options_with_a_halo_are_refused(scene, tmp_path, capsys, option):
    # a halo shares no copies: options that act on them are refused with --consensus-halo,
    # before anything is written (without it they choose shared copies: test_blocks)
    out = tmp_path / "out"
    assert main(["train", "--scene", str(scene), "--out", str(out), "--blocks", "2", "--consensus-halo", option]) == 2
    err = capsys.readouterr().err
    assert "--consensus-halo" in err and option in err and err.count("\n") == 1, err
    assert not out.exists()
