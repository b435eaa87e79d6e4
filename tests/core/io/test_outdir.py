"""The output-folder rule: never over an input, never over foreign files, one run at a time."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from core.cli import main
from core.errors import TesseraError
from core.io.outdir import LOCK, MARKER, claim_output
from tests.conftest import ROOT
from tests.helpers.scenes import write_png


def listing(root: Path) -> dict[str, str]:
    """Every file under ``root`` with its content hash (the before/after comparison)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def photos(tmp_path):
    d = tmp_path / "photos"
    for i in range(3):
        write_png(d / f"p{i}.png", 32, 24, seed=i)
    (d / "notes.txt").write_text("the user's own file")
    return d


@pytest.mark.parametrize("where", ["same", "parent", "inside"])
def test_sfm_out_over_the_photos_exits_2_and_changes_nothing(photos, where, capsys):
    out = {"same": photos, "parent": photos.parent, "inside": photos / "scene"}[where]
    before = listing(photos.parent)
    assert main(["sfm", "--images", str(photos), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err and "input" in err
    assert listing(photos.parent) == before
    assert not (photos / "scene").exists()


def test_a_folder_of_foreign_files_is_refused(tmp_path, photos, capsys):
    other = tmp_path / "mine"
    other.mkdir()
    (other / "thesis.tex").write_text("years of work")
    before = listing(other)
    assert main(["sfm", "--images", str(photos), "--out", str(other)]) == 2
    assert "did not write" in capsys.readouterr().err
    assert listing(other) == before


def test_out_is_a_file_or_under_a_file(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(TesseraError, match="not a folder"):
        claim_output(f, "train")
    with pytest.raises(TesseraError, match="is a file"):
        claim_output(f / "sub", "train")
    assert f.read_text() == "x"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_read_only_parent(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(TesseraError, match="permission denied"):
            claim_output(ro / "out", "train")
    finally:
        ro.chmod(0o700)


def test_same_command_output_is_reused_other_command_is_refused(tmp_path):
    out = tmp_path / "out"
    with claim_output(out, "train"):
        (out / "gaussians.ply").write_text("model")
    assert json.loads((out / MARKER).read_text())["command"] == "train"
    assert not (out / LOCK).exists()
    with claim_output(out, "train"):
        pass
    with pytest.raises(TesseraError, match="output of 'train'"):
        claim_output(out, "sfm")


def test_second_run_stops_naming_the_holder(tmp_path):
    out = tmp_path / "out"
    with claim_output(out, "train"):
        with pytest.raises(TesseraError, match=f"pid {os.getpid()}"):
            claim_output(out, "train")


def test_stale_lock_of_a_killed_run_is_taken_over_and_leftovers_go(tmp_path):
    out = tmp_path / "out"
    with claim_output(out, "train"):
        (out / "gaussians.ply").write_text("model")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / LOCK).write_text(json.dumps(dict(pid=dead.pid, host=os.uname().nodename, command="train")))
    (out / ".checkpoint.pt.abc.tmp").write_text("partial")
    (out / "blocks").mkdir()
    (out / "blocks" / ".part.ply.x.tmp").write_text("partial")
    with claim_output(out, "train"):
        assert json.loads((out / LOCK).read_text())["pid"] == os.getpid()
    assert sorted(p.name for p in out.rglob("*")) == sorted([MARKER, "gaussians.ply", "blocks"])


def test_failed_run_leaves_no_empty_output(tmp_path):
    out = tmp_path / "new"
    with pytest.raises(RuntimeError):
        with claim_output(out, "train"):
            raise RuntimeError("bad scene")
    assert not out.exists()


def test_concurrent_train_on_one_out_second_exits_2(tmp_path):
    """A live process holds the lock; the CLI's second run stops at once with its pid."""
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c",
                               "import sys, time; from core.io.outdir import claim_output\n"
                               f"c = claim_output({str(out)!r}, 'train'); print('held', flush=True); time.sleep(30)"],
                              cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        r = subprocess.run([sys.executable, "-m", "core", "train", "--scene", str(tmp_path / "none"),
                            "--out", str(out)], cwd=ROOT, capture_output=True, text=True)
        assert r.returncode == 2 and f"pid {holder.pid}" in r.stderr and "Traceback" not in r.stderr
    finally:
        holder.kill()
        holder.wait()


def test_full_disk_is_found_before_any_work(tmp_path, monkeypatch):
    import shutil as sh

    usage = sh.disk_usage(tmp_path)
    monkeypatch.setattr("core.io.outdir.shutil.disk_usage", lambda p: usage._replace(free=10 * 2**20))
    with pytest.raises(TesseraError, match="only 10 MiB free"):
        claim_output(tmp_path / "out", "train")
    assert not (tmp_path / "out").exists()


def test_sfm_interrupted_leaves_nothing(tmp_path):
    """SIGTERM while features are extracted: exit 130, one line, no output folder left."""
    import signal
    import time

    from tests.helpers.scenes import write_png

    photos = tmp_path / "photos"
    for i in range(12):
        write_png(photos / f"p{i:02d}.png", 640, 480, seed=i)
    out = tmp_path / "scene"
    p = subprocess.Popen([sys.executable, "-m", "core", "sfm", "--images", str(photos), "--out", str(out),
                          "--threads", "1"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not (out / ".work").exists() and time.time() < deadline:
        time.sleep(0.02)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and err.strip().startswith("interrupted:") and err.count("\n") == 1, err
    assert not out.exists()


def test_unwritable_parent_is_found_before_any_work(tmp_path, monkeypatch):
    """As root every folder is writable, so the check is driven through os.access here."""
    monkeypatch.setattr("core.io.outdir.os.access", lambda p, mode: False)
    with pytest.raises(TesseraError, match="permission denied"):
        claim_output(tmp_path / "out", "train")
    assert not (tmp_path / "out").exists()
