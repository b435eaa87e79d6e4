"""``python -m core sfm`` on two torch.distributed ranks (the rank variables alone, and two
real torchrun launchers): the adaptive pipeline's clusters are mapped by both ranks and
rank 0 writes the scene."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from core.io.scene import read_scene
from core.sfm.poses import compare_poses
from tests.helpers.launch import free_port, kill_tree, ranks, torchrun, two_launchers


def _sfm(root, out):
    return ["sfm", "--images", str(root), "--out", str(out), "--method", "adaptive", "--cluster-size", "4",
            "--single-max", "0", "--threads", "1", "--rank-timeout-s", "300"]


def _check_run(procs, out, truth) -> dict:
    """Every process (ranks or launchers) ended cleanly, both ranks mapped clusters, the scene matches the truth; its
    cameras ``{name: cam_from_world}``."""
    results = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), [r[1][-2000:] for r in results]
    lines = "".join(r[0] for r in results)
    assert lines.count("registered 8/8 photos") == 1 and "rank 1: mapped" in lines
    report = json.loads((out / "report.json").read_text())
    assert {c["rank"] for c in report["adaptive"]["clusters"]} == {0, 1}  # both ranks mapped clusters
    cameras = {f.name: f.camera.cam_from_world for f in read_scene(out).frames}
    errors = compare_poses(cameras, truth)
    assert errors["registered"] == 8 and np.max(errors["rotation_deg"]) < 1.0
    return cameras


def test_clusters_are_mapped_on_every_rank(herz_photos, tmp_path):
    root, truth = herz_photos
    _check_run(ranks(_sfm(root, tmp_path / "scene"), 2), tmp_path / "scene", truth)


@pytest.mark.slow
def test_two_torchrun_launchers_equal_one(herz_photos, tmp_path):
    """#19: two real launchers (--nnodes 2, one process each) reconstruct what one launcher
    with two processes does: the same registered photos, rotations within 0.01°."""
    root, truth = herz_photos
    one = _check_run([torchrun(1, 2, free_port(), _sfm(root, tmp_path / "one"))], tmp_path / "one", truth)
    port = free_port()
    two = _check_run([torchrun(2, 1, port, _sfm(root, tmp_path / "two")) for _ in range(2)], tmp_path / "two", truth)
    assert sorted(one) == sorted(two)
    errors = compare_poses(two, one)  # after a Sim3: both frames are the mapper's own
    assert np.max(errors["rotation_deg"]) < 0.01, errors["rotation_deg"]


def test_a_failing_rank_0_releases_the_others(tmp_path):
    """Bad input on rank 0: one-line error there, and rank 1 ends instead of waiting."""
    argv = ["sfm", "--images", str(tmp_path / "missing"), "--out", str(tmp_path / "scene"),
            "--rank-timeout-s", "120"]
    procs = ranks(argv, 2)
    results = [p.communicate(timeout=300) for p in procs]
    assert procs[0].returncode == 2 and results[0][1].startswith("error: ")
    assert procs[1].returncode == 0 and "rank 1: mapped 0 clusters" in results[1][0]


@pytest.mark.slow
def test_a_killed_launcher_leaves_rank_0_with_one_line_and_no_scene(herz_photos, tmp_path):
    """#19: the second launcher (and its rank) killed once the ranks have met: rank 0 stops at
    its first cluster round with one line naming the lost peer and what to do, and leaves no
    half-written scene."""
    root, _ = herz_photos
    out = tmp_path / "scene"
    host, other = two_launchers(_sfm(root, out), stagger_s=2.0)
    deadline = time.time() + 120
    while not out.exists() and time.time() < deadline and host.poll() is None:
        time.sleep(0.2)  # rank 0 claims the output after the ranks have met
    assert out.exists(), host.communicate()[1][-3000:]
    kill_tree(other.pid)
    other.wait()
    _, err = host.communicate(timeout=300)
    ours = [ln for ln in err.splitlines() if "lost contact" in ln]
    assert host.returncode != 0 and len(ours) == 1, err[-3000:]
    assert "rank 0 of 2" in ours[0] and "during SfM" in ours[0] and "start every launcher again" in ours[0]
    assert "[rank0]: Traceback" not in err, err[-3000:]
    assert not (out / "transforms.json").exists()
