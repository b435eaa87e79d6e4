"""Intermediate models of a long run (``--snapshot-every N``): ``OUT/snapshots/step_NNNNNN.ply``
every N steps, and in ``OUT/snapshots/times.json`` the wall seconds of training up to each
(``[{"step": s, "wall_s": t}, ...]``, taken before the snapshot is written).

A curve of held-out PSNR against wall time is what says which of two ways of training gets
to a quality sooner (``benchmarks.blocks``); a user can also look at a model mid-run. A
resumed run continues the clock from the entry of the step it resumes from (the time lost
between the stop and the resume is not counted), and drops entries and snapshots beyond
that step (a fresh run, all of an earlier run's).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ..io.atomic import atomic_write_text

FOLDER = "snapshots"


class Snapshots:
    def __init__(self, out: Path, every: int, start_step: int = 0):
        self.dir, self.every = Path(out) / FOLDER, every
        self.times = [t for t in read_times(Path(out)) if t["step"] <= start_step] if start_step else []
        for old in self.dir.glob("step_*.ply") if every > 0 else []:  # an earlier run's, beyond this one's start
            if int(old.stem.split("_")[1]) > start_step:
                old.unlink()
        offset = self.times[-1]["wall_s"] if self.times else 0.0
        self.t0 = time.perf_counter() - offset

    def due(self, step: int) -> bool:
        return self.every > 0 and step % self.every == 0

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def path(self, step: int) -> Path:
        return snapshot_path(self.dir.parent, step)

    def record(self, step: int, wall_s: float) -> None:
        """Add ``step``'s entry (its PLY written by the caller) and rewrite times.json."""
        self.times = [t for t in self.times if t["step"] < step] + [dict(step=step, wall_s=round(wall_s, 3))]
        atomic_write_text(self.dir / "times.json", json.dumps(self.times))


def snapshot_path(out: Path, step: int) -> Path:
    """``OUT/snapshots/step_NNNNNN.ply``."""
    return Path(out) / FOLDER / f"step_{step:06d}.ply"


def read_times(out: Path) -> list[dict]:
    """The entries of ``OUT/snapshots/times.json`` (none if absent), in step order."""
    path = Path(out) / FOLDER / "times.json"
    if not path.is_file():
        return []
    return sorted(json.loads(path.read_text()), key=lambda t: t["step"])
