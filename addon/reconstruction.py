"""Import Photos & Reconstruct as a background job: ``python -m core sfm``, then one Blender
camera per photo (OpenCV → Blender axes, lens/sensor/shift from the intrinsics, the photo
as background) and the sparse points as a point cloud, in a new collection.

The job shares the scene's one job slot with training (``training.current_job``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..datagen.blender import pose_camera
from ..core.errors import TesseraError
from ..core.io.colmap_points import read_points3d
from ..core.io.transforms import Frame, read_transforms
from . import jobs, training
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
               "--method", self.method]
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
    except (TesseraError, OSError) as e:
        return Outcome(jobs.State.FAILED, f"reconstruction finished but cannot be imported: {e}")
    n = sum(1 for o in coll.objects if o.type == "CAMERA")
    return Outcome(state, f"reconstructed {n} cameras into {job.request.out_dir}")


def camera_object(frame: Frame, collection) -> bpy.types.Object:
    """A Blender camera reproducing ``frame``'s pinhole camera, its photo as background."""
    cam = frame.camera
    data = bpy.data.cameras.new(frame.image_path.stem)
    data.show_background_images = True
    bg = data.background_images.new()
    bg.image = bpy.data.images.load(str(frame.image_path), check_existing=True)
    obj = bpy.data.objects.new(frame.image_path.stem, data)
    pose_camera(obj, cam)
    obj["tessera_size"] = (cam.width, cam.height)  # render resolution that matches the intrinsics
    collection.objects.link(obj)
    return obj


def point_cloud(name: str, xyz: np.ndarray, rgb: np.ndarray, collection) -> bpy.types.Object:
    """Sparse points ``[P, 3]`` as vertices with a ``color`` point attribute."""
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(xyz))
    mesh.vertices.foreach_set("co", xyz.astype(np.float32).ravel())
    attr = mesh.color_attributes.new("color", "FLOAT_COLOR", "POINT")
    rgba = np.c_[rgb.astype(np.float32) / 255.0, np.ones(len(rgb), np.float32)]
    attr.data.foreach_set("color", rgba.ravel())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def import_reconstruction(context, out_dir: Path):
    """A collection with the cameras of ``out_dir/transforms.json`` and its sparse points."""
    out_dir = Path(out_dir)
    frames = read_transforms(out_dir)
    coll = bpy.data.collections.new(f"Tessera {out_dir.name}")
    context.scene.collection.children.link(coll)
    for f in frames:
        camera_object(f, coll)
    sparse = out_dir / "sparse" / "0"
    if sparse.is_dir():
        xyz, rgb = read_points3d(sparse)
        point_cloud(f"{out_dir.name} points", xyz, rgb, coll)
    first = frames[0].camera
    render = context.scene.render
    render.resolution_x, render.resolution_y, render.resolution_percentage = first.width, first.height, 100
    return coll
