"""``python -m core.envsetup --venv DIR --requirements FILE``: a compute environment for the
add-on's jobs, built beside the old one and swapped in only when it is complete.

Run by the interpreter the environment is made from (Blender's own Python 3.11, or one the
user names); standard library only. Steps, each one JSON progress record on stdout
(``{"stage", "fraction", "text"}``): create ``DIR.partial`` (``venv`` with pip), install
the pinned requirements into it (``pip install -r FILE``, one record per package pip
reports collecting and when it installs), check that ``import core`` works there, then
move ``DIR`` aside, ``DIR.partial`` into place and remove the old one. A failure — pip's
``ERROR:`` lines name the package — removes ``DIR.partial``, leaves ``DIR`` as it was and
exits 2 with one ``error: …`` line; SIGTERM (the add-on's Cancel) does the same.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import venv
from pathlib import Path

PACKAGE = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)")


def emit(stage: str, fraction: float, text: str) -> None:
    print(json.dumps({"stage": stage, "fraction": round(fraction, 4), "text": text}), flush=True)


def requirement_names(path: Path) -> list[str]:
    names = []
    for line in path.read_text().splitlines():
        m = PACKAGE.match(line.split("#", 1)[0])
        if m and not line.lstrip().startswith("-"):
            names.append(m.group(1).lower().replace("_", "-"))
    return names


def python_of(env: Path) -> Path:
    return env / ("Scripts/python.exe" if sys.platform == "win32" else "bin/python")


class Failed(Exception):
    pass


def pip_install(python: Path, requirements: Path, names: list[str], extra: list[str]) -> None:
    """``pip install -r``, a progress record per package collected and at the install."""
    cmd = [str(python), "-m", "pip", "install", "--disable-pip-version-check", "--progress-bar", "off",
           "-r", str(requirements), *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    _children.append(proc)
    errors, seen = [], set()
    for line in proc.stdout:
        line = line.rstrip()
        m = re.match(r"(?:Collecting|Requirement already satisfied:)\s+([A-Za-z0-9._-]+)", line)
        if m:
            seen.add(m.group(1).lower().replace("_", "-"))
            emit("install", 0.1 + 0.75 * min(len(seen) / max(len(names), 1), 1.0),
                 f"collecting {m.group(1)} ({len(seen)}/{len(names)})")
        elif line.startswith("Installing collected packages"):
            emit("install", 0.85, "installing the packages")
        elif line.startswith("ERROR:"):
            errors.append(re.sub(r" \(from versions: [^)]*\)", "", line[len("ERROR:"):].strip()))
    if proc.wait() != 0:
        raise Failed("pip: " + (" / ".join(errors[-2:]) if errors else f"exit status {proc.returncode}"))


def check(python: Path, package_root: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(package_root), "PYTHONDONTWRITEBYTECODE": "1"}
    r = subprocess.run([str(python), "-c", "import core"], env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise Failed("the new environment cannot import core: " + (r.stderr.strip().splitlines() or ["?"])[-1])


_children: list[subprocess.Popen] = []


def build(target: Path, requirements: Path, package_root: Path, pip_args: list[str]) -> None:
    partial = target.with_name(target.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        emit("venv", 0.0, f"creating a virtual environment (Python {sys.version.split()[0]})")
        venv.EnvBuilder(with_pip=True, clear=True).create(partial)
        names = requirement_names(requirements)
        emit("install", 0.1, f"installing {len(names)} pinned packages")
        pip_install(python_of(partial), requirements, names, pip_args)
        emit("check", 0.9, "checking the new environment")
        check(python_of(partial), package_root)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    old = target.with_name(target.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if target.exists():
        target.rename(old)
    partial.rename(target)
    shutil.rmtree(old, ignore_errors=True)
    emit("done", 1.0, f"compute environment ready: {python_of(target)}")


def _terminate(signum, frame):
    for p in _children:
        if p.poll() is None:
            p.terminate()
    raise Failed("cancelled")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m core.envsetup", description=__doc__.splitlines()[0])
    ap.add_argument("--venv", type=Path, required=True, help="the environment folder to create or replace")
    ap.add_argument("--requirements", type=Path, required=True, help="pinned requirements (requirements.lock)")
    ap.add_argument("--pip-arg", action="append", default=[], help="one more pip install argument (repeatable)")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    if not args.requirements.is_file():
        print(f"error: {args.requirements}: requirements file not found", file=sys.stderr)
        return 2
    try:
        build(args.venv.resolve(), args.requirements.resolve(), Path(__file__).resolve().parents[1], args.pip_arg)
    except Failed as e:
        print(f"error: {args.venv}: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {e.filename or args.venv}: {e.strerror}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
