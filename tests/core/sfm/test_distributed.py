"""``python -m core sfm`` on two torch.distributed ranks (as torchrun starts them): the
adaptive pipeline's clusters are mapped by both ranks and rank 0 writes the scene."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np

from core.io.scene import read_scene
from core.sfm.poses import compare_poses

ROOT = Path(__file__).resolve().parents[3]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(argv: list[str], world: int) -> list[subprocess.Popen]:
    """The processes torchrun would start: same command, env:// rendezvous variables."""
    port = _free_port()
    procs = []
    for rank in range(world):
        env = dict(os.environ, RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                   MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
        procs.append(subprocess.Popen([sys.executable, "-m", "core", *argv], cwd=ROOT, env=env,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    return procs


def test_clusters_are_mapped_on_every_rank(herz_photos, tmp_path):
    root, truth = herz_photos
    out = tmp_path / "scene"
    argv = ["sfm", "--images", str(root), "--out", str(out), "--method", "adaptive", "--cluster-size", "4",
            "--single-max", "0", "--threads", "1", "--rank-timeout-s", "300"]
    procs = _launch(argv, 2)
    results = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [r[1][-2000:] for r in results]
    assert "registered 8/8 photos" in results[0][0] and "rank 1: mapped" in results[1][0]
    report = json.loads((out / "report.json").read_text())
    ranks = {c["rank"] for c in report["adaptive"]["clusters"]}
    assert ranks == {0, 1}  # both ranks mapped clusters
    scene = read_scene(out)
    errors = compare_poses({f.name: f.camera.cam_from_world for f in scene.frames}, truth)
    assert errors["registered"] == 8 and np.max(errors["rotation_deg"]) < 1.0


def test_a_failing_rank_0_releases_the_others(tmp_path):
    """Bad input on rank 0: one-line error there, and rank 1 ends instead of waiting."""
    argv = ["sfm", "--images", str(tmp_path / "missing"), "--out", str(tmp_path / "scene"),
            "--rank-timeout-s", "120"]
    procs = _launch(argv, 2)
    results = [p.communicate(timeout=300) for p in procs]
    assert procs[0].returncode == 2 and results[0][1].startswith("error: ")
    assert procs[1].returncode == 0 and "rank 1: mapped 0 clusters" in results[1][0]
