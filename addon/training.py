"""Training as a background job: start it for a scene, ``tick`` it until it ends, import.

The modal operator calls ``tick`` on a timer; scripts and tests call it in a loop. A
scene has at most one job (``jobs.JOBS`` keyed by the scene's pointer).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import bpy

from ..core.errors import TesseraError
from . import environment, jobs
from .gaussians_object import import_gaussians
from .refined_cameras import move_cameras, refined_frames
from .preferences import ADDON_PACKAGE


@dataclass
class Outcome:
    state: jobs.State
    message: str = ""
    object: bpy.types.Object | None = None
    warnings: tuple[str, ...] = ()  # shown as warnings beside the message (e.g. photos left out)


def key(scene) -> int:
    return scene.as_pointer()


def current_job(scene) -> jobs.Job | None:
    return jobs.JOBS.get(key(scene))


def python_path(context) -> Path:
    """The interpreter jobs run (``environment.python_path``)."""
    return environment.python_path(context)


def work_dir(context) -> str:
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences.work_dir if addon else ""


def device(context) -> str:
    """The ``device`` preference (cpu, cuda, mps) that training jobs run on."""
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences.device if addon else "cpu"


def train_request(context) -> jobs.TrainRequest:
    """The scene's training settings as a request, on the preferred device (the scene's own
    options come later on the command line, so a ``--device`` there wins)."""
    req = context.scene.tessera_train.request(work_dir(context))
    return replace(req, extra=("--device", device(context)) + req.extra)


def start_job(context, req, label: str) -> jobs.Job:
    """Start the job of request ``req`` (anything with ``argv(python)``) for the scene."""
    scene = context.scene
    if current_job(scene) is not None:
        raise TesseraError(f"scene {scene.name!r} already has a job running")
    argv = req.argv(python_path(context))
    folder = environment.job_folder(context, argv[3] if argv[1:3] == ["-m", "core"] else "job")
    job = jobs.Job(argv, label=label, request=req, cwd=folder, cache=environment.cache_dir())
    try:
        job.start()
    except OSError as e:
        environment.drop_job_folder(folder)
        raise TesseraError(f"cannot start the job: {e.strerror}", job.argv[0]) from None
    jobs.JOBS[key(scene)] = job
    return job


def start(context) -> jobs.Job:
    """Start ``python -m core train`` with the scene's settings; ``TesseraError`` if it cannot."""
    req = train_request(context)
    return start_job(context, req, f"training on {req.scene_dir}")


def cancel(scene) -> None:
    job = current_job(scene)
    if job is not None:
        job.cancel()


def collect(context) -> tuple[jobs.Job | None, jobs.State]:
    """Poll the scene's job; once it has ended, forget it (the caller takes its result)."""
    job = current_job(context.scene)
    if job is None:
        return None, jobs.State.CANCELLED
    state = job.poll()
    if state is not jobs.State.RUNNING:
        del jobs.JOBS[key(context.scene)]
        environment.drop_job_folder(job.cwd)
    return job, state


def poll(context, running_text: str | None = None) -> tuple[jobs.Job | None, jobs.State, Outcome | None]:
    """``collect``, with the outcome already made when there is nothing else to do (no job,
    or a running one: its progress text, or ``running_text``); else the ended job, its state
    and None, for the caller to take the result."""
    job, state = collect(context)
    if job is None:
        return None, state, Outcome(state, "no job")
    if state is jobs.State.RUNNING:
        return job, state, Outcome(state, running_text or job.progress.text)
    return job, state, None


def tick(context) -> Outcome:
    """Poll the scene's job; when it has ended, forget it and (on success) import its result."""
    job, state, outcome = poll(context)
    if outcome is not None:
        return outcome
    if state is jobs.State.FAILED:
        return Outcome(state, job.error)
    if state is jobs.State.CANCELLED:
        return Outcome(state, f"training cancelled; {job.request.out_dir} keeps its checkpoint to resume")
    try:
        frames = refined_frames(job.request.out_dir) if job.request.refine_poses else None
        obj = import_gaussians(context, str(job.request.result))
    except (TesseraError, OSError) as e:
        return Outcome(jobs.State.FAILED, f"training finished but its result cannot be imported: {e}")
    text = f"trained {len(obj.data.vertices)} Gaussians into {job.request.out_dir}"
    if frames is not None:
        moved = move_cameras(context.scene, frames)
        text += f"; {len(moved)} cameras moved to their refined poses"
    return Outcome(state, text, obj)
