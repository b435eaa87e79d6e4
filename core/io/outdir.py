"""The output-folder rule every writing command follows (numpy-free, stdlib only).

``claim_output(out, command, inputs)``, before any work:
- ``out`` may be new, empty, or an earlier output of the same command (its marker file
  ``.tessera-output.json`` says so); never a file, never a folder holding anything else,
  never one of the inputs or a folder that contains one (nor, for a photo folder searched
  recursively, a folder inside it);
- its parent must be writable and have ``min_free_bytes`` free;
- a lock file ``.tessera-lock`` (pid, host, start time) is held for the run: a second run
  on the same folder stops at once naming the holder; a lock whose process is gone (a
  killed run) is stale and taken over.
Leftover temporary files of killed runs (``.*.tmp`` anywhere inside ``out``, the work
folder ``.work``) are removed when a folder is claimed: the lock makes them nobody's.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import TesseraError

MARKER = ".tessera-output.json"
LOCK = ".tessera-lock"
MIN_FREE_BYTES = 64 * 2**20
WORK = ".work"  # a command's scratch space inside its output folder


@dataclass
class OutputClaim:
    """A claimed output folder; ``release()`` (or leaving the ``with`` block) drops the lock."""

    path: Path
    command: str
    lock_path: Path
    created: bool  # the folder did not exist before the claim

    def release(self, failed: bool = False) -> None:
        """Drop the lock; after a failure, a folder this claim created and nothing else was
        written into is removed again (nothing half-written is left)."""
        if failed and self.created and {p.name for p in self.path.iterdir()} <= {MARKER, LOCK}:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        with contextlib.suppress(FileNotFoundError):
            if _read_json(self.lock_path).get("pid") == os.getpid():
                self.lock_path.unlink()

    def __enter__(self) -> "OutputClaim":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.release(failed=exc_type is not None)


def _read_json(path: Path) -> dict:
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return value if isinstance(value, dict) else {}


def _inside(a: Path, b: Path) -> bool:
    """``a`` is ``b`` or lies inside it (resolved paths)."""
    return a == b or b in a.parents


def check_not_input(out: Path, inputs: list[Path], option: str = "--out", inside_ok: bool = False) -> None:
    """``TesseraError`` if ``out`` is an input or contains one, or (unless ``inside_ok``)
    lies inside one."""
    o = out.resolve()
    for i in inputs:
        r = Path(i).resolve()
        if (_inside(o, r) and not (inside_ok and o != r)) or _inside(r, o):
            where = "is" if o == r else ("is inside" if _inside(o, r) else "contains")
            raise TesseraError(f"{option} {where} the input {i}: choose a separate output folder "
                               "(Tessera never writes into or over its inputs)", out)


def _check_existing(out: Path, command: str) -> None:
    if not out.is_dir():
        raise TesseraError("output exists and is not a folder: choose a folder path", out)
    names = [n for n in os.listdir(out) if n != LOCK]
    if not names:
        return
    marker = _read_json(out / MARKER)
    if not marker:
        raise TesseraError("output folder is not empty and holds files Tessera did not write: choose a new "
                           "or empty folder (nothing was changed)", out)
    if marker.get("command") != command:
        raise TesseraError(f"output folder holds the output of '{marker.get('command')}', not '{command}': "
                           "choose another folder", out)


def _check_parent(out: Path, min_free_bytes: int) -> None:
    """``out`` (or its nearest existing ancestor) is a writable folder with enough free space."""
    p = out.parent
    while not p.exists():
        p = p.parent
    if not p.is_dir():
        raise TesseraError(f"cannot create the output folder: {p} is a file", out)
    target = out if out.exists() else p
    if not os.access(target, os.W_OK | os.X_OK):
        raise TesseraError(f"cannot write to {target}: permission denied", out)
    free = shutil.disk_usage(target).free
    if free < min_free_bytes:
        raise TesseraError(f"only {free / 2**20:.0f} MiB free on the output's disk "
                           f"(at least {min_free_bytes / 2**20:.0f} MiB needed)", out)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _take_lock(out: Path, command: str) -> Path:
    lock = out / LOCK
    record = dict(pid=os.getpid(), host=socket.gethostname(), command=command,
                  started=time.strftime("%Y-%m-%d %H:%M:%S"))
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        except FileExistsError:
            held = _read_json(lock)
            same_host = held.get("host") == socket.gethostname()
            if held and (not same_host or _alive(int(held.get("pid", -1)))):
                raise TesseraError(f"another run is writing here: '{held.get('command')}' pid {held.get('pid')} "
                                   f"on {held.get('host')} since {held.get('started')} "
                                   f"(wait for it, or remove {LOCK} if that run is gone)", out) from None
            with contextlib.suppress(FileNotFoundError):
                lock.unlink()  # stale: its process is gone (or the file is unreadable)
            continue
        with os.fdopen(fd, "w") as f:
            json.dump(record, f)
        return lock
    raise TesseraError("cannot take the output folder's lock", out)


def remove_leftovers(folder: Path) -> None:
    """Temporary files and folders of killed runs inside ``folder`` (``.*.tmp``, ``.work``)."""
    shutil.rmtree(folder / WORK, ignore_errors=True)
    for p in list(folder.rglob(".*.tmp")):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                p.unlink()


def check_output(out: str | os.PathLike, command: str, inputs: list = (), inside_ok: bool = True,
                 min_free_bytes: int = MIN_FREE_BYTES, option: str = "--out") -> None:
    """The checks of ``claim_output`` alone (see the module doc), changing nothing: for a
    writer that builds its folder elsewhere and moves it into place (it then ``write_marker``s)."""
    out = Path(out)
    check_not_input(out, [Path(i) for i in inputs], option, inside_ok)
    if out.exists():
        _check_existing(out, command)
    _check_parent(out, min_free_bytes)


def claim_output(out: str | os.PathLike, command: str, inputs: list = (), inside_ok: bool = True,
                 min_free_bytes: int = MIN_FREE_BYTES, option: str = "--out") -> OutputClaim:
    """Check ``out`` for ``command`` (see the module doc), create it, mark it, lock it.
    ``inside_ok``: ``out`` may lie inside an input folder (not for photos searched recursively)."""
    out = Path(out)
    created = not out.exists()
    check_output(out, command, inputs, inside_ok, min_free_bytes, option)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise TesseraError(f"cannot create the output folder: {e.strerror}", out) from None
    lock = _take_lock(out, command)
    try:
        write_marker(out, command)
        remove_leftovers(out)
    except BaseException:
        with contextlib.suppress(OSError):
            lock.unlink()
        raise
    return OutputClaim(out, command, lock, created)


def write_marker(out: Path, command: str) -> None:
    """Mark ``out`` as ``command``'s own output."""
    marker = out / MARKER
    if _read_json(marker).get("command") == command:
        return
    try:
        marker.write_text(json.dumps(dict(command=command, format=1)))
    except OSError as e:
        raise TesseraError(f"cannot write to the output folder: {e.strerror}", out) from None
