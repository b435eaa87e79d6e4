"""The one exception type for errors a user can cause."""

from __future__ import annotations

import os


class TesseraError(Exception):
    """Bad input or an impossible request; the message names the input and the problem.

    Internal invariants use ``assert``; everything a user can trigger (a malformed file,
    a missing image, a wrong argument) raises this, and the CLI prints it without a
    traceback.
    """

    def __init__(self, message: str, path: str | os.PathLike | None = None):
        self.path = None if path is None else os.fspath(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


class Interrupted(TesseraError):
    """The user stopped a run (Ctrl-C or SIGTERM); the message says what was kept. Exit 130."""

    exit_code = 130
