"""``python -m core info``: summaries of every kind of input; bad input → message, exit 2."""

import subprocess
import sys

import numpy as np

from core.cli import main
from core.gaussians import Gaussians
from core.io.colmap import SparseModel, write_colmap
from core.io.ply import write_ply
from core.io.scene import read_scene
from core.io.splat import write_splat
from core.io.transforms import Frame, write_transforms
from tests.conftest import ROOT
from tests.helpers.scenes import ring_cameras, write_png


def make_scene(tmp_path):
    cams = ring_cameras(5, width=32, height=24)
    frames = [Frame(write_png(tmp_path / "images" / f"{i}.png", 32, 24), c, "test" if i == 4 else "train")
              for i, c in enumerate(cams)]
    write_transforms(tmp_path / "transforms.json", frames)
    pts = np.random.default_rng(0).normal(size=(12, 3))
    write_colmap(tmp_path / "sparse" / "0", SparseModel(frames, pts, np.zeros((12, 3), np.uint8)),
                 tmp_path / "images")
    write_ply(tmp_path / "gaussians.ply", Gaussians.random(7, sh_degree=1))
    return tmp_path


def test_read_scene(tmp_path):
    s = read_scene(make_scene(tmp_path))
    assert len(s.frames) == 5 and len(s.split("test")) == 1
    assert s.points.shape == (12, 3) and s.gaussians_path.name == "gaussians.ply"
    assert s.sparse_dir == tmp_path / "sparse" / "0"


def test_info_each_kind(tmp_path, capsys):
    make_scene(tmp_path)
    assert main(["info", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "images: 5 (1 test, 4 train)" in out and "32x24 (5)" in out
    assert "sparse points: 12" in out and "7 Gaussians, SH degree 1" in out
    assert main(["info", str(tmp_path / "sparse" / "0")]) == 0
    assert "COLMAP model" in capsys.readouterr().out
    write_splat(tmp_path / "g.splat", Gaussians.random(9))
    assert main(["info", str(tmp_path / "g.splat")]) == 0
    assert "9 Gaussians, SH degree 0" in capsys.readouterr().out


def test_info_bad_input_exits_nonzero_without_traceback(tmp_path):
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    for target in [tmp_path / "bad.ply", tmp_path / "missing.ply", tmp_path]:
        r = subprocess.run([sys.executable, "-m", "core", "info", str(target)], cwd=ROOT,
                           capture_output=True, text=True)
        assert r.returncode == 2, r.stderr
        assert r.stderr.startswith("error: ") and "Traceback" not in r.stderr
        assert str(target) in r.stderr
