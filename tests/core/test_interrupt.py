"""Ctrl-C / SIGTERM during training: a checkpoint at the current step, one line, exit 130;
``--resume`` then ends with the model an uninterrupted run writes."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from tests.conftest import ROOT
from tests.helpers.splat_scene import make_scene


def _cmd(scene, out, *extra):
    return [sys.executable, "-m", "core", "train", "--scene", str(scene), "--out", str(out), "--steps", "150",
            "--init-points", "300", "--sh-degree", "1", "--checkpoint-every", "1000", "--progress-json",
            "--progress-every", "5", "--threads", "1", *extra]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_then_resume_equals_an_uninterrupted_run(tmp_path, sig):
    scene = make_scene(tmp_path / "scene", n_views=6, size=24)
    straight = subprocess.run(_cmd(scene, tmp_path / "straight"), cwd=ROOT, capture_output=True, text=True)
    assert straight.returncode == 0, straight.stderr
    p = subprocess.Popen(_cmd(scene, tmp_path / "cut"), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    assert p.stdout.readline().startswith('{"step"')  # training has started
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "checkpoint saved" in lines[0] and "--resume" in lines[0]
    assert (tmp_path / "cut" / "checkpoint.pt").is_file() and not (tmp_path / "cut" / "gaussians.ply").exists()
    resumed = subprocess.run(_cmd(scene, tmp_path / "cut", "--resume"), cwd=ROOT, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert (tmp_path / "cut" / "gaussians.ply").read_bytes() == (tmp_path / "straight" / "gaussians.ply").read_bytes()


def test_resume_with_other_settings_or_fewer_steps_is_refused(tmp_path):
    scene = make_scene(tmp_path / "scene", n_views=6, size=24)
    base = _cmd(scene, tmp_path / "o")
    assert subprocess.run(base, cwd=ROOT, capture_output=True).returncode == 0
    for extra, message in [(["--seed", "3"], "--seed 0 (now 3)"), (["--sh-degree", "2"], "--sh-degree 1 (now 2)"),
                           (["--downscale", "2"], "--downscale 1.0 (now 2.0)")]:
        r = subprocess.run(base + ["--resume"] + extra, cwd=ROOT, capture_output=True, text=True)
        assert r.returncode == 2 and message in r.stderr and r.stderr.count("\n") == 1, r.stderr
    fewer = [a if a != "150" else "30" for a in base] + ["--resume"]
    r = subprocess.run(fewer, cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "at step 150, beyond --steps 30" in r.stderr
