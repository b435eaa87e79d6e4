"""Per-stage timings and statistics of an SfM run, written as report.json."""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field


@dataclass
class Report:
    """Stage timings (seconds) and statistics, in the order they happened."""

    timings: dict[str, float] = field(default_factory=dict)
    stats: dict[str, object] = field(default_factory=dict)

    @contextlib.contextmanager
    def stage(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start

    def as_json(self) -> dict:
        return {"timings_s": {k: round(v, 3) for k, v in self.timings.items()},
                "total_s": round(sum(self.timings.values()), 3), **self.stats}


def reconstruction_stats(rec) -> dict:
    """Registered images, points, observations and reprojection error of a pycolmap model."""
    return {"registered_images": rec.num_reg_images(), "points": rec.num_points3D(),
            "observations": rec.compute_num_observations(),
            "mean_track_length": round(rec.compute_mean_track_length(), 3) if rec.num_points3D() else 0.0,
            "mean_reprojection_error_px": round(rec.compute_mean_reprojection_error(), 4)}
