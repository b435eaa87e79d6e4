"""Per-stage timings and statistics of an SfM run, written as report.json; with
``--progress-json``, one JSON progress record per stage (and per mapped cluster).

A record is ``{"stage", "fraction", "text", "elapsed_s", "eta_s"}``: the fraction is the
share of a typical run's time (``WEIGHTS``) of the stages finished so far, never falling,
and the ETA extrapolates the elapsed time from it.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import dataclass, field
from typing import Callable

# Rough share of a run's time per stage (from the demo's report.json: matching and mapping dominate);
# only the progress bar's pace depends on it.
WEIGHTS = {"inputs": 0.01, "extraction": 0.14, "pairs": 0.01, "matching": 0.30, "mapping": 0.44,
           "guidance": 0.20, "partition": 0.01, "clusters": 0.14, "alignment": 0.03, "merge": 0.02,
           "completion": 0.02, "covisible": 0.02, "final_bundle_adjustment": 0.03,
           "prior_bundle_adjustment": 0.03, "output": 0.04}
LABELS = {"inputs": "reading photos", "extraction": "SIFT features", "pairs": "choosing pairs",
          "matching": "matching pairs", "mapping": "mapping", "guidance": "global guidance",
          "partition": "clusters", "clusters": "mapping clusters", "alignment": "aligning clusters",
          "merge": "merging clusters", "completion": "registering the rest", "covisible": "co-visible pairs",
          "final_bundle_adjustment": "bundle adjustment", "prior_bundle_adjustment": "bundle adjustment with priors",
          "output": "writing the scene"}


def json_lines(record: dict) -> None:
    print(json.dumps(record), flush=True)


@dataclass
class Report:
    """Stage timings (seconds) and statistics, in the order they happened; ``progress``
    receives the progress records (``json_lines`` prints them)."""

    timings: dict[str, float] = field(default_factory=dict)
    stats: dict[str, object] = field(default_factory=dict)
    progress: Callable[[dict], None] | None = None
    _done: float = 0.0  # weight of the stages finished
    _shown: float = 0.0  # the last fraction sent
    _t0: float = field(default_factory=time.perf_counter)
    _seen: set = field(default_factory=set)

    @contextlib.contextmanager
    def stage(self, name: str):
        start = time.perf_counter()
        self._emit(name, self._done, LABELS.get(name, name))
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start
            if name not in self._seen:  # a stage run twice (adaptive's retry) counts once
                self._done = min(self._done + WEIGHTS.get(name, 0.0), 0.99)
                self._seen.add(name)

    def tick(self, name: str, done: int, total: int) -> None:
        """Within stage ``name`` (running): ``done`` of ``total`` items."""
        f = self._done + WEIGHTS.get(name, 0.0) * done / max(total, 1)
        self._emit(name, f, f"{LABELS.get(name, name)} {done}/{total}")

    def _emit(self, name: str, fraction: float, text: str) -> None:
        if self.progress is None:
            return
        self._shown = max(self._shown, min(fraction, 0.99))
        elapsed = time.perf_counter() - self._t0
        eta = elapsed * (1 - self._shown) / self._shown if self._shown >= 0.05 else None
        self.progress({"stage": name, "fraction": round(self._shown, 4), "text": text,
                       "elapsed_s": round(elapsed, 1), "eta_s": None if eta is None else round(eta, 1)})

    def finished(self) -> None:
        """The last record: fraction 1."""
        self._shown = 1.0
        self._emit("done", 1.0, "done")

    def as_json(self) -> dict:
        return {"timings_s": {k: round(v, 3) for k, v in self.timings.items()},
                "total_s": round(sum(self.timings.values()), 3), **self.stats}


def reconstruction_stats(rec) -> dict:
    """Registered images, points, observations and reprojection error of a pycolmap model."""
    return {"registered_images": rec.num_reg_images(), "points": rec.num_points3D(),
            "observations": rec.compute_num_observations(),
            "mean_track_length": round(rec.compute_mean_track_length(), 3) if rec.num_points3D() else 0.0,
            "mean_reprojection_error_px": round(rec.compute_mean_reprojection_error(), 4)}
