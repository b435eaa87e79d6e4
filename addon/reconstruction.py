"""Import Photos & Reconstruct as a background job: ``python -m core sfm``, then one Blender
camera per photo (OpenCV → Blender axes, lens/sensor/shift from the intrinsics, the photo
as background) and the sparse points as a point cloud, in a new collection.

The job shares the scene's one job slot with training (``training.current_job``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..core.errors import TesseraError
from ..core.io.transforms import read_json
from . import jobs, training
from .cameras_import import create_cameras, read_camera_source
from .training import Outcome, cancel, current_job  # noqa: F401  (the job-operator api)


@dataclass
class SfmRequest:
    """One reconstruction job; ``argv`` is its command line."""

    images_dir: Path  # folder of photos
    out_dir: Path  # scene folder the job writes (images/, sparse/0, transforms.json)
    method: str = "adaptive"  # incremental, global or adaptive
    priors: str = ""  # priors file, "exif", or "" for none

    def argv(self, python) -> list[str]:
        cmd = [str(python), "-m", "core", "sfm", "--images", str(self.images_dir), "--out", str(self.out_dir),
               "--method", self.method, "--progress-json"]
        return cmd + (["--priors", self.priors] if self.priors else [])


def start(context) -> jobs.Job:
    req = context.scene.tessera_sfm.request(training.work_dir(context))
    job = training.start_job(context, req, f"reconstruction of {req.images_dir}")
    job.progress.text = "structure from motion"
    return job


def tick(context) -> Outcome:
    job, state, outcome = training.poll(context, "structure from motion (features, matching, mapping)")
    if outcome is not None:
        return outcome
    if state is not jobs.State.DONE:
        return Outcome(state, job.error if state is jobs.State.FAILED else "reconstruction cancelled")
    try:
        coll = import_reconstruction(context, job.request.out_dir)
        warnings = tuple(read_json(Path(job.request.out_dir) / "report.json", "the SfM report").get("warnings", []))
    except (TesseraError, OSError) as e:
        return Outcome(jobs.State.FAILED, f"reconstruction finished but cannot be imported: {e}")
    n = sum(1 for o in coll.objects if o.type == "CAMERA")
    return Outcome(state, f"reconstructed {n} cameras into {job.request.out_dir}", warnings=warnings)


def import_reconstruction(context, out_dir: Path):
    """A collection with the cameras of ``out_dir/transforms.json`` and its sparse points."""
    coll, _ = create_cameras(context, read_camera_source(Path(out_dir) / "transforms.json"))
    return coll
