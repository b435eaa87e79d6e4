"""Background jobs: ``python -m core <verb> …`` in a child process (no bpy here).

The child runs in a job folder of its own (not the installed extension's), finds ``core``
through ``PYTHONPATH`` (the package root: the checkout, or the installed extension), and
keeps every cache — bytecode, numba's, matplotlib's, torch's — under a cache folder the
add-on gives (its user folder), so nothing is ever written into the installed package
(``child_env``). A reader thread parses each stdout line as JSON (the ``--progress-json``
records: ``step, total, loss, psnr, gaussians, eta_s``) into a queue; ``Job.poll`` drains
it into ``Job.progress`` and returns the job's ``State``. ``cancel`` terminates the child
(then kills it after a timeout); whatever the child wrote (the trainer's checkpoint) stays
for ``--resume``. A failure's message is the CLI's ``error: …`` line on stderr (it names
the failing input), else the last stderr line and the exit status.

One job per scene: ``JOBS`` maps a key (the add-on uses the scene's pointer) to its job.
"""

from __future__ import annotations

import enum
import json
import os
import queue
import subprocess
import sys
import threading
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

CHECKOUT = Path(__file__).resolve().parents[1]  # the package root: core/, addon/ (and, in a checkout, .venv/)


def venv_python(venv: Path) -> Path:
    """The interpreter of the virtual environment ``venv``."""
    if sys.platform == "win32":
        return venv / "Scripts" / "python.exe"
    return venv / "bin" / "python"


def default_python(root: Path = CHECKOUT) -> Path:
    """The project's virtual-environment interpreter under ``root``."""
    return venv_python(root / ".venv")


class State(enum.Enum):
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


@dataclass
class Progress:
    fraction: float = 0.0  # in [0, 1]
    text: str = "starting"
    record: dict = field(default_factory=dict)  # the last JSON record


def describe(rec: dict) -> tuple[float, str]:
    """Fraction done and a one-line status from a progress record (trainer, register or sfm format)."""
    if isinstance(rec.get("fraction"), (int, float)):  # a command of weighted stages (sfm)
        eta = rec.get("eta_s")
        text = str(rec.get("text") or rec.get("stage", ""))
        return min(max(float(rec["fraction"]), 0.0), 1.0), text + (f" · ETA {eta:.0f} s" if eta else "")
    step, total = rec.get("step"), rec.get("total")
    if not step or not total:
        return 0.0, str(rec)
    if rec.get("stage"):  # a command of a few stages (register)
        return min((step - 1) / total, 1.0), f"{rec['stage']} ({step}/{total})"
    parts = [f"step {step}/{total}"]
    if rec.get("psnr") is not None:
        parts.append(f"PSNR {rec['psnr']:.1f} dB")
    if rec.get("gaussians") is not None:
        parts.append(f"{rec['gaussians']} Gaussians")
    if rec.get("eta_s") is not None:
        parts.append(f"ETA {rec['eta_s']:.0f} s")
    return min(step / total, 1.0), " · ".join(parts)


def child_env(cache: Path | None = None, package_root: Path = CHECKOUT) -> dict[str, str]:
    """The child's environment: without Blender's Python settings (the child has its own
    venv), ``core`` importable from ``package_root``, and every cache under ``cache``."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONHOME", "PYTHONPATH")}
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = str(package_root)
    if cache is not None:
        env.update(PYTHONPYCACHEPREFIX=str(cache / "pycache"), NUMBA_CACHE_DIR=str(cache / "numba"),
                   MPLCONFIGDIR=str(cache / "matplotlib"), TORCH_HOME=str(cache / "torch"),
                   TORCHINDUCTOR_CACHE_DIR=str(cache / "torchinductor"), XDG_CACHE_HOME=str(cache))
    return env


class Job:
    """One child process; ``start`` it, ``poll`` it from the UI thread, ``cancel`` it."""

    def __init__(self, argv: list[str], label: str, cwd: Path = CHECKOUT, request=None,
                 cache: Path | None = None):
        self.argv, self.label, self.cwd, self.cache = [str(a) for a in argv], label, Path(cwd), cache
        self.request = request  # what the job was started for (e.g. a TrainRequest)
        self.progress = Progress()
        self.state = State.RUNNING
        self.returncode: int | None = None
        self.proc: subprocess.Popen | None = None
        self._lines: queue.Queue = queue.Queue()
        self._stderr: deque[str] = deque(maxlen=200)
        self._threads: list[threading.Thread] = []

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def start(self) -> "Job":
        """Start the child; ``OSError`` if the interpreter cannot be run."""
        self.proc = subprocess.Popen(self.argv, cwd=self.cwd, env=child_env(self.cache),
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, bufsize=1)
        for target, stream in ((self._read_stdout, self.proc.stdout), (self._read_stderr, self.proc.stderr)):
            t = threading.Thread(target=target, args=(stream,), daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def _read_stdout(self, stream) -> None:
        for line in stream:
            try:
                rec = json.loads(line)
            except ValueError:
                continue  # not a progress record (a library's message)
            if isinstance(rec, dict):
                self._lines.put(rec)

    def _read_stderr(self, stream) -> None:
        for line in stream:
            if line.strip():
                self._stderr.append(line.rstrip())

    def _drain(self) -> None:
        while True:
            try:
                rec = self._lines.get_nowait()
            except queue.Empty:
                return
            frac, text = describe(rec)
            self.progress = Progress(frac, text, rec)

    def poll(self) -> State:
        """Take in the progress received so far; the job's state (RUNNING until it exits)."""
        self._drain()
        if self.state is not State.RUNNING or self.proc is None:
            return self.state
        code = self.proc.poll()
        if code is None:
            return State.RUNNING
        for t in self._threads:
            t.join(timeout=2.0)  # read the last lines before judging
        self._drain()
        self.returncode = code
        self.state = State.DONE if code == 0 else State.FAILED
        if self.state is State.DONE:
            self.progress = Progress(1.0, "done", self.progress.record)
        return self.state

    def cancel(self, timeout: float = 5.0) -> None:
        """Terminate the child, kill it if it has not exited after ``timeout`` s, reap it."""
        if self.proc is None or self.state is not State.RUNNING:
            return
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.returncode = self.proc.returncode
        self.state = State.CANCELLED
        self.progress = Progress(self.progress.fraction, "cancelled", self.progress.record)

    def wait(self, interval: float = 0.1, timeout: float | None = None) -> State:
        """Poll until the job ends (for scripts and tests); cancels it after ``timeout`` s."""
        import time

        t0 = time.monotonic()
        while self.poll() is State.RUNNING:
            if timeout is not None and time.monotonic() - t0 > timeout:
                self.cancel()
                break
            time.sleep(interval)
        return self.state

    @property
    def stderr(self) -> list[str]:
        return list(self._stderr)

    @property
    def error(self) -> str:
        """Why the job failed: the CLI's ``error: …`` line, else the last stderr line and the status."""
        for line in reversed(self._stderr):
            if line.startswith("error: "):
                return f"{self.label}: {line[len('error: '):]}"
        last = self._stderr[-1] if self._stderr else "no output"
        return f"{self.label}: exit status {self.returncode}: {last}"


@dataclass
class TrainRequest:
    """What one training job does; ``argv`` is its command line."""

    scene_dir: Path  # scene folder (transforms.json or COLMAP sparse/, images)
    out_dir: Path  # output folder: gaussians.ply, checkpoint.pt (resumed if present)
    steps: int = 30_000  # training steps
    blocks: int = 1  # K blocks for blockwise training; passed as --blocks only when > 1
    workers: int = 1  # N worker processes of blockwise training; passed as --workers only when > 1
    extra: tuple[str, ...] = ()  # further ``python -m core train`` options, e.g. ("--init-points", "5000")
    refine_poses: bool = False  # --refine-poses: the cameras optimised too (OUT/cameras)
    random_background: bool = False  # --random-background: photos with alpha leave no background haze

    def argv(self, python: Path | str) -> list[str]:
        cmd = [str(python), "-m", "core", "train", "--scene", str(self.scene_dir), "--out", str(self.out_dir),
               "--steps", str(self.steps), "--progress-json", "--resume"]
        if self.blocks > 1:
            cmd += ["--blocks", str(self.blocks)]
        if self.workers > 1:
            cmd += ["--workers", str(self.workers)]
        if self.refine_poses:
            cmd += ["--refine-poses"]
        if self.random_background:
            cmd += ["--random-background"]
        return cmd + list(self.extra)

    @property
    def result(self) -> Path:
        return self.out_dir / "gaussians.ply"


JOBS: dict[object, Job] = {}  # one job per key (the scene), until the add-on collects it


def cancel_all() -> None:
    """Cancel every job (the add-on unregisters)."""
    for job in list(JOBS.values()):
        job.cancel()
    JOBS.clear()
