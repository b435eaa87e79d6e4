"""Blockwise training under two real ``torchrun`` launchers on this machine (``--nnodes 2``,
one process each, c10d rendezvous on 127.0.0.1, gloo): both launchers end cleanly, and the
merged model equals the one-launcher run (``--nnodes 1 --nproc-per-node 2``)."""

from __future__ import annotations

import numpy as np
import pytest

from core.io.ply import read_ply
from tests.helpers.launch import free_port, torchrun
from tests.helpers.splat_scene import make_scene

TRAIN = ["train", "--steps", "60", "--blocks", "2", "--sh-degree", "1", "--checkpoint-every", "30",
         "--densify-refine-stop", "40", "--consensus-interval", "10", "--timeout-s", "120"]


@pytest.mark.slow
def test_two_launchers_equal_one(tmp_path):
    scene = make_scene(tmp_path / "scene", n_views=12, size=32, points=True, layout="strip")
    one = torchrun(1, 2, free_port(), TRAIN + ["--scene", str(scene), "--out", str(tmp_path / "one")])
    out, err = one.communicate(timeout=600)
    assert one.returncode == 0, err[-3000:]
    port = free_port()
    launchers = [torchrun(2, 1, port, TRAIN + ["--scene", str(scene), "--out", str(tmp_path / "two")])
                 for _ in range(2)]
    results = [p.communicate(timeout=600) for p in launchers]
    assert [p.returncode for p in launchers] == [0, 0], [r[1][-3000:] for r in results]
    assert sum("held-out PSNR" in r[0] for r in results) == 1  # rank 0 merges and evaluates, once
    assert any("blocks trained; rank 0 writes" in r[1] for r in results)
    a, b = read_ply(tmp_path / "one" / "gaussians.ply"), read_ply(tmp_path / "two" / "gaussians.ply")
    assert len(a) == len(b) > 0
    for field in ("means", "quats", "log_scales", "opacity_logits", "sh"):
        np.testing.assert_allclose(getattr(b, field), getattr(a, field), atol=1e-5, err_msg=field)
