"""Register Gaussians (a background job) and Merge Gaussians, for splat objects in the scene.

Register: the selected Gaussians object (source) is aligned to the active one (target).
Both are written in world space (each with its ``matrix_world``) to a temporary folder,
``python -m core register`` finds ``target_from_source`` between those world-space fields,
and the source object's ``matrix_world`` becomes ``target_from_source @ matrix_world``;
its previous matrix is kept on the object (``tessera_matrix_before_register``). The job
shares the scene's one job slot with training and reconstruction.

Merge: the selected Gaussians objects become one object in world space — each carried by
its own ``matrix_world`` (means, rotations, scales and SH rotated, ``transform_gaussians``)
— unlike Ctrl+J, which moves positions only.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ..core.errors import TesseraError
from ..core.io.ply import write_ply
from ..core.register.merge import merge
from . import jobs, training
from .gaussians_object import create_gaussians_object, gaussians_from_object, is_gaussians_object
from .training import Outcome, cancel, current_job  # noqa: F401  (the job-operator api)
from .transform import transform_gaussians

BEFORE = "tessera_matrix_before_register"


@dataclass
class RegisterRequest:
    """One registration job; ``argv`` is its command line."""

    source: Path  # world-space PLY of the source object
    target: Path
    out_dir: Path  # registration.json goes here
    source_name: str  # the Blender object moved when the job succeeds
    folder: Path  # the temporary folder holding all of the above
    scale: bool = False

    def argv(self, python) -> list[str]:
        cmd = [str(python), "-m", "core", "register", "--source", str(self.source), "--target", str(self.target),
               "--out", str(self.out_dir), "--progress-json"]
        return cmd + (["--scale"] if self.scale else [])


def source_and_target(context) -> tuple[bpy.types.Object, bpy.types.Object]:
    """The selected Gaussians object that is not active (source) and the active one (target)."""
    target = context.active_object
    if not is_gaussians_object(target):
        raise TesseraError("make the Gaussians object to align to active (click it last)")
    others = [o for o in context.selected_objects if o is not target and is_gaussians_object(o)]
    if len(others) != 1:
        raise TesseraError(f"select exactly one other Gaussians object to move (selected: {len(others)})")
    return others[0], target


def world_ply(obj, path: Path) -> Path:
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    g, _ = transform_gaussians(gaussians_from_object(obj), np.array(obj.matrix_world))
    write_ply(path, g)
    return path


def start(context, scale: bool = False) -> jobs.Job:
    source, target = source_and_target(context)
    folder = Path(tempfile.mkdtemp(prefix="tessera-register-"))
    try:
        req = RegisterRequest(world_ply(source, folder / "source.ply"), world_ply(target, folder / "target.ply"),
                              folder / "result", source.name, folder, scale)
        job = training.start_job(context, req, f"registration of {source.name} to {target.name}")
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    job.progress.text = "registration"
    return job


def tick(context) -> Outcome:
    job, state, outcome = training.poll(context)
    if outcome is not None:
        return outcome
    req = job.request
    try:
        if state is jobs.State.FAILED:  # name the objects, not the temporary files
            return Outcome(state, job.error.replace(f"{req.source}: ", "").replace(str(req.target), "the target"))
        if state is not jobs.State.DONE:
            return Outcome(state, "registration cancelled")
        return apply_result(req)
    finally:
        shutil.rmtree(req.folder, ignore_errors=True)


def apply_result(req: RegisterRequest) -> Outcome:
    obj = bpy.data.objects.get(req.source_name)
    if obj is None:
        return Outcome(jobs.State.FAILED, f"{req.source_name!r} was deleted while it was being registered")
    rep = json.loads((req.out_dir / "registration.json").read_text())
    T = np.array(rep["target_from_source"])
    before = np.array(obj.matrix_world)
    obj[BEFORE] = before.ravel().tolist()
    obj.matrix_world = Matrix((T @ before).tolist())  # rows
    return Outcome(jobs.State.DONE, f"moved {obj.name}: overlap {rep['overlap']:.0%}, "
                                    f"fitness {rep['fitness']:.2f}, scale {rep['scale']:.4f}")


def merge_objects(context, objects: list) -> bpy.types.Object:
    """One new Gaussians object (identity transform) with every splat of ``objects`` in world
    space; the objects themselves are removed. ``TesseraError`` for fewer than two."""
    objects = [o for o in objects if is_gaussians_object(o)]
    if len(objects) < 2:
        raise TesseraError("select two or more Gaussians objects to merge")
    fields = []
    for o in objects:
        if o.mode == "EDIT":
            o.update_from_editmode()
        fields.append(transform_gaussians(gaussians_from_object(o), np.array(o.matrix_world))[0])
    name = objects[0].name
    for o in objects:
        bpy.data.objects.remove(o)
    return create_gaussians_object(context, merge(fields), f"{name} merged")
