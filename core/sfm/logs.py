"""COLMAP's own log files go into the output folder (``OUT/logs``), not the system temp folder.

COLMAP logs through glog: this process is redirected with ``pycolmap.logging.log_dir``;
worker processes spawned meanwhile (cluster mapping) inherit ``GLOG_log_dir``, which glog
reads when it starts. Both are restored afterwards. A failed run takes its logs with it
(nothing half-written is left): ``--verbose`` shows them on stderr as they are written.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path


@contextlib.contextmanager
def colmap_logs(folder: Path, verbose: bool = False):
    import pycolmap

    shutil.rmtree(folder, ignore_errors=True)  # this run's logs only
    folder.mkdir(parents=True)
    old = pycolmap.logging.log_dir, pycolmap.logging.alsologtostderr, os.environ.get("GLOG_log_dir")
    pycolmap.logging.log_dir, pycolmap.logging.alsologtostderr = str(folder), verbose
    os.environ["GLOG_log_dir"] = str(folder)
    try:
        yield folder
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    finally:
        pycolmap.logging.log_dir, pycolmap.logging.alsologtostderr, old_env = old
        if old_env is None:
            os.environ.pop("GLOG_log_dir", None)
        else:
            os.environ["GLOG_log_dir"] = old_env


@contextlib.contextmanager
def log_flags_kept():
    """Restore glog's stderr flags after a pycolmap call that changes them for the rest of
    the process (``global_mapping`` and ``bundle_adjustment`` turn ``alsologtostderr`` on)."""
    import pycolmap

    old = pycolmap.logging.logtostderr, pycolmap.logging.alsologtostderr
    try:
        yield
    finally:
        pycolmap.logging.logtostderr, pycolmap.logging.alsologtostderr = old
