"""The background Job class (no bpy in it): progress lines, failures, cancellation."""

from __future__ import annotations

import importlib
import json
import sys
import time

import pytest

from tests.addon.helpers import gone


@pytest.fixture
def jobs(tessera):
    return importlib.import_module(f"{tessera.__name__}.addon.jobs")


def child(code: str) -> list[str]:
    return [sys.executable, "-c", code]


PROGRESS = "\n".join([
    "import json, sys",
    "print('a library says hello')",
    *[f"print(json.dumps(dict(step={s}, total=4, loss=0.1, psnr=20.0, gaussians=7, eta_s=1.0)), flush=True)"
      for s in (1, 2, 3, 4)],
])


def test_progress_lines_are_parsed(jobs, tmp_path):
    job = jobs.Job(child(PROGRESS), "fake training", cwd=tmp_path).start()
    assert job.wait(timeout=30) is jobs.State.DONE and job.returncode == 0
    assert job.progress.fraction == 1.0 and job.progress.record["step"] == 4


def test_describe_a_trainer_record(jobs):
    frac, text = jobs.describe(dict(step=5, total=20, loss=0.1, psnr=21.04, gaussians=300, eta_s=12.2))
    assert frac == 0.25 and text == "step 5/20 · PSNR 21.0 dB · 300 Gaussians · ETA 12 s"


def test_cli_error_line_is_the_message(jobs, tmp_path):
    code = "import sys; print('error: /data/scene: not a scene folder', file=sys.stderr); sys.exit(2)"
    job = jobs.Job(child(code), "training on /data/scene", cwd=tmp_path).start()
    assert job.wait(timeout=30) is jobs.State.FAILED and job.returncode == 2
    assert job.error == "training on /data/scene: /data/scene: not a scene folder"


def test_crash_reports_exit_status_and_last_line(jobs, tmp_path):
    job = jobs.Job(child("raise SystemExit('boom')"), "job", cwd=tmp_path).start()
    assert job.wait(timeout=30) is jobs.State.FAILED
    assert job.error == "job: exit status 1: boom"


def test_child_runs_in_its_folder_with_core_importable_and_caches_outside(jobs, tmp_path):
    code = ("import core.gaussians, os, sys, json; print(json.dumps(dict(cwd=os.getcwd(), "
            "core=core.gaussians.__file__, numba=os.environ['NUMBA_CACHE_DIR'], pyc=sys.pycache_prefix)))")
    (tmp_path / "job").mkdir()
    job = jobs.Job(child(code), "cwd", cwd=tmp_path / "job", cache=tmp_path / "cache")
    assert job.start().wait(timeout=60) is jobs.State.DONE, job.stderr
    rec = job.progress.record
    assert rec["cwd"] == str(tmp_path / "job")
    assert rec["core"].startswith(str(jobs.CHECKOUT))  # found through PYTHONPATH, not the folder
    assert rec["numba"] == str(tmp_path / "cache" / "numba") and rec["pyc"] == str(tmp_path / "cache" / "pycache")


def test_cancel_terminates_the_child(jobs, tmp_path):
    job = jobs.Job(child("import time; print('{\"step\": 1, \"total\": 9}', flush=True); time.sleep(60)"),
                   "sleeper", cwd=tmp_path).start()
    t0 = time.monotonic()
    while job.poll() is jobs.State.RUNNING and not job.progress.record and time.monotonic() - t0 < 20:
        time.sleep(0.05)
    assert job.progress.record == {"step": 1, "total": 9}
    job.cancel()
    assert job.state is jobs.State.CANCELLED and gone(job.pid)
    assert job.poll() is jobs.State.CANCELLED


def test_cancel_kills_a_child_that_ignores_terminate(jobs, tmp_path):
    code = ("import signal, time, json; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "print(json.dumps({'step': 0}), flush=True); time.sleep(60)")
    job = jobs.Job(child(code), "stubborn", cwd=tmp_path).start()
    while not job.progress.record:  # SIGTERM is ignored once the first line is out
        assert job.poll() is jobs.State.RUNNING
        time.sleep(0.05)
    t0 = time.monotonic()
    job.cancel(timeout=0.5)
    assert gone(job.pid) and time.monotonic() - t0 < 10
    assert job.returncode == -9


def test_train_request_command_line(jobs, tmp_path):
    req = jobs.TrainRequest(tmp_path / "s", tmp_path / "o", steps=20, blocks=4, workers=2,
                            extra=("--seed", "3"))
    argv = req.argv("py")
    assert argv[:4] == ["py", "-m", "core", "train"]
    assert argv[argv.index("--steps") + 1] == "20" and "--progress-json" in argv and "--resume" in argv
    assert argv[argv.index("--blocks") + 1] == "4" and argv[argv.index("--workers") + 1] == "2"
    assert argv[-2:] == ["--seed", "3"]
    plain = jobs.TrainRequest(tmp_path, tmp_path).argv("py")
    assert "--blocks" not in plain and "--random-background" not in plain
    assert "--random-background" in jobs.TrainRequest(tmp_path, tmp_path, random_background=True).argv("py")
    assert req.result == tmp_path / "o" / "gaussians.ply"
    json.dumps(argv)  # plain strings
