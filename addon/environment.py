"""Where jobs run from: the interpreter, the job folders and the caches.

The interpreter is, in order: the one chosen in the preferences; the compute environment
the add-on set up under its user folder (``bpy.utils.extension_path_user``, which
survives upgrades: ``setup.py``); a development checkout's ``.venv``. Each job runs in a
folder of its own under the work folder (or the user folder), and its caches go under
the user folder, so nothing is written into the installed extension.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import bpy

from ..core.errors import TesseraError
from . import jobs
from .preferences import ADDON_PACKAGE

FIX = "Preferences → Add-ons → Tessera → Set up compute environment (or choose a Python interpreter)"


def user_dir(sub: str = "") -> Path:
    """The extension's user folder (or ``sub`` inside it), created if needed."""
    return Path(bpy.utils.extension_path_user(ADDON_PACKAGE, path=sub, create=True))


def venv_dir() -> Path:
    return user_dir() / "venv"


def preferences(context):
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon else None


def python_path(context) -> Path:
    """The interpreter jobs run (see the module docstring); ``TesseraError`` with the fix."""
    prefs = preferences(context)
    chosen = prefs.python if prefs else ""
    if chosen:
        path = Path(bpy.path.abspath(chosen))
        if not path.is_file():
            raise TesseraError("Python interpreter not found: set it in the Tessera preferences", path)
        return path
    for path in (jobs.venv_python(venv_dir()), jobs.default_python()):
        if path.is_file():
            return path
    raise TesseraError(f"no compute environment yet: {FIX}")


def job_folder(context, verb: str) -> Path:
    """A new working folder for one job: WORK/.tessera-jobs/VERB-TIME-N (WORK: the work
    folder preference, else the user folder)."""
    prefs = preferences(context)
    work = Path(bpy.path.abspath(prefs.work_dir)) if prefs and prefs.work_dir else user_dir()
    root = work / ".tessera-jobs"
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for n in range(1000):
        folder = root / f"{verb}-{stamp}-{n}"
        try:
            folder.mkdir()
            return folder
        except FileExistsError:
            continue
    raise TesseraError("cannot make a job folder", root)


def cache_dir() -> Path:
    return user_dir("cache")


def drop_job_folder(folder: Path) -> None:
    """Remove a job's folder when the job left nothing in it."""
    try:
        os.rmdir(folder)
    except OSError:
        pass
