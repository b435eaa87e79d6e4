"""Blockwise training under two real ``torchrun`` launchers on this machine (``--nnodes 2``,
one process each, c10d rendezvous on 127.0.0.1, gloo): both launchers end cleanly, and the
merged model equals the one-launcher run (``--nnodes 1 --nproc-per-node 2``); a launcher
killed mid-run (a machine lost) leaves the other with one line, and ``--resume`` on two
launchers completes the run as if nothing had happened."""

from __future__ import annotations

import time

import numpy as np
import pytest

from core.io.ply import read_ply
from tests.helpers.launch import free_port, kill_tree, torchrun, two_launchers
from tests.helpers.splat_scene import make_scene

TRAIN = ["train", "--steps", "60", "--blocks", "2", "--sh-degree", "1", "--checkpoint-every", "30",
         "--densify-refine-stop", "40", "--consensus-interval", "10", "--timeout-s", "120"]
FIELDS = ("means", "quats", "log_scales", "opacity_logits", "sh")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return make_scene(tmp_path_factory.mktemp("tscene"), n_views=12, size=32, points=True, layout="strip")


def _same_model(a_dir, b_dir):
    a, b = read_ply(a_dir / "gaussians.ply"), read_ply(b_dir / "gaussians.ply")
    assert len(a) == len(b) > 0
    for field in FIELDS:
        np.testing.assert_allclose(getattr(b, field), getattr(a, field), atol=1e-5, err_msg=field)


@pytest.mark.slow
@pytest.mark.parametrize("method", [["--consensus-halo"], []], ids=["halo", "default"])
def test_two_launchers_equal_one(scene, tmp_path, method):
    # a halo (its exchange an all-gather) and the default, which this 2-block strip makes
    # averaging by owner (its rounds all-reduces; test_blocks: the choice)
    one = torchrun(1, 2, free_port(), TRAIN + method + ["--scene", str(scene), "--out", str(tmp_path / "one")])
    out, err = one.communicate(timeout=600)
    assert one.returncode == 0, err[-3000:]
    launchers = two_launchers(TRAIN + method + ["--scene", str(scene), "--out", str(tmp_path / "two")])
    results = [p.communicate(timeout=600) for p in launchers]
    assert [p.returncode for p in launchers] == [0, 0], [r[1][-3000:] for r in results]
    assert sum("held-out PSNR" in r[0] for r in results) == 1  # rank 0 merges and evaluates, once
    assert any("blocks trained; rank 0 writes" in r[1] for r in results)
    _same_model(tmp_path / "one", tmp_path / "two")


@pytest.mark.slow
def test_a_killed_launcher_is_reported_and_resume_on_two_launchers_completes(scene, tmp_path):
    args = lambda out: ["train", "--scene", str(scene), "--out", str(out), "--steps", "300",  # noqa: E731
                        "--blocks", "2", "--sh-degree", "1", "--checkpoint-every", "20",
                        "--densify-refine-stop", "40", "--consensus-interval", "10", "--timeout-s", "60"]
    straight = torchrun(1, 2, free_port(), args(tmp_path / "straight"))
    _, err = straight.communicate(timeout=600)
    assert straight.returncode == 0, err[-3000:]
    out = tmp_path / "cut"
    host, other = two_launchers(args(out), stagger_s=2.0)
    ckpt = out / "blocks" / "block_1" / "checkpoint.pt"
    deadline = time.time() + 300
    while not ckpt.exists() and time.time() < deadline and host.poll() is None:
        time.sleep(0.2)
    assert ckpt.exists(), host.communicate()[1][-3000:]
    kill_tree(other.pid)
    other.wait()
    t0 = time.time()
    _, err = host.communicate(timeout=300)
    assert host.returncode != 0 and time.time() - t0 < 120
    ours = [ln for ln in err.splitlines() if "lost contact" in ln]
    assert len(ours) == 1 and "rank 0 of 2" in ours[0] and "--resume" in ours[0] and "step " in ours[0], err[-3000:]
    assert "[rank0]: Traceback" not in err, err[-3000:]
    print(ours[0])  # the worker's line, not gloo's traceback
    assert not (out / "gaussians.ply").exists()
    resumed = two_launchers(args(out) + ["--resume"])
    results = [p.communicate(timeout=600) for p in resumed]
    assert [p.returncode for p in resumed] == [0, 0], [r[1][-3000:] for r in results]
    _same_model(tmp_path / "straight", out)
