"""Preferences → Set up compute environment (a background job) and Check environment.

Set up: ``python -m core.envsetup`` run by Blender's own Python 3.11 (or the interpreter
named in the preferences' "Base interpreter"), making ``<user folder>/venv`` from the
``requirements.lock`` shipped inside the extension; the job shares the job machinery
(progress, Esc cancels) but is one per Blender session, not per scene. The previous
environment stays usable until the new one is complete.
Check: the chosen interpreter reports Python, numpy, torch (and its device), pycolmap
and numba versions, with a one-line fix for what is missing.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from ..core.errors import TesseraError
from . import environment, jobs
from .training import Outcome

REQUIREMENTS = jobs.CHECKOUT / "requirements.lock"
_job: jobs.Job | None = None


def base_python(context) -> Path:
    prefs = environment.preferences(context)
    chosen = getattr(prefs, "base_python", "") if prefs else ""
    return Path(chosen) if chosen else Path(sys.executable)


def requirements(context) -> Path:
    prefs = environment.preferences(context)
    chosen = getattr(prefs, "requirements", "") if prefs else ""
    return Path(chosen) if chosen else REQUIREMENTS


def current_job(scene=None) -> jobs.Job | None:
    return _job


def start(context) -> jobs.Job:
    global _job
    if _job is not None:
        raise TesseraError("the compute environment is being set up already")
    req = requirements(context)
    if not req.is_file():
        raise TesseraError("requirements file not found (the extension build should hold it)", req)
    argv = [str(base_python(context)), "-m", "core.envsetup", "--venv", str(environment.venv_dir()),
            "--requirements", str(req)]
    folder = environment.job_folder(context, "envsetup")
    job = jobs.Job(argv, "compute environment set-up", cwd=folder, cache=environment.cache_dir())
    try:
        job.start()
    except OSError as e:
        environment.drop_job_folder(folder)
        raise TesseraError(f"cannot run the base interpreter: {e.strerror}", argv[0]) from None
    job.progress.text = "creating the compute environment"
    _job = job
    return job


def tick(context) -> Outcome:
    global _job
    job = _job
    if job is None:
        return Outcome(jobs.State.CANCELLED, "no set-up running")
    state = job.poll()
    if state is jobs.State.RUNNING:
        return Outcome(state, job.progress.text)
    _job = None
    environment.drop_job_folder(job.cwd)
    if state is jobs.State.DONE:
        return Outcome(state, job.progress.text)
    return Outcome(state, job.error if state is jobs.State.FAILED else "set-up cancelled")


def cancel(scene=None) -> None:
    if _job is not None:
        _job.cancel()


CHECK = r"""
import importlib, json, platform, sys
out = {"python": sys.version.split()[0], "executable": sys.executable}
for name in ("numpy", "torch", "pycolmap", "numba", "bpy"):
    try:
        out[name] = getattr(importlib.import_module(name), "__version__", "?")
    except Exception as e:
        out[name] = None
try:
    import torch
    out["device"] = "cuda" if torch.cuda.is_available() else (
        "mps" if getattr(torch.backends, "mps", None) and torch.backends.mps.is_available() else "cpu")
except Exception:
    out["device"] = None
print(json.dumps(out))
"""

FIXES = {"numpy": "numpy is missing", "torch": "torch is missing: training and registration cannot run",
         "pycolmap": "pycolmap is missing: Reconstruct cannot run", "numba": "numba is missing: training is slow"}


def check(context) -> list[str]:
    """Lines describing the jobs' interpreter; the last says what to do, if anything."""
    python = environment.python_path(context)
    try:
        r = subprocess.run([str(python), "-c", CHECK], capture_output=True, text=True, timeout=120,
                           env=jobs.child_env(environment.cache_dir()))
        info = json.loads(r.stdout.strip().splitlines()[-1])
    except (OSError, subprocess.TimeoutExpired, ValueError, IndexError):
        raise TesseraError("the interpreter does not run Python: " + environment.FIX, python) from None
    lines = [f"Python {info['python']} at {info['executable']}"]
    lines += [f"{k} {info[k]}" for k in ("numpy", "torch", "pycolmap", "numba") if info.get(k)]
    if info.get("device"):
        lines.append(f"torch device: {info['device']}")
    missing = [FIXES[k] for k in FIXES if not info.get(k)]
    if missing:
        lines.append(f"{'; '.join(missing)}. Fix: {environment.FIX}")
    elif not info["python"].startswith("3.11"):
        lines.append(f"Python {info['python']}: Tessera pins Python 3.11. Fix: {environment.FIX}")
    else:
        lines.append("ready")
    return lines
