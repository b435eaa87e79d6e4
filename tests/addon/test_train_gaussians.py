"""Train Gaussians runs ``python -m core train`` as a job and imports its result.

There is no event loop in bpy module mode, so the modal operator's timer step
(``training.tick``) is driven by hand; ``execute`` (scripts, background mode) blocks.
"""

from __future__ import annotations

import importlib
import sys
import time

import pytest

import bpy
from core.io.ply import read_ply
from tests.addon.helpers import Modal, addon_module, gone, object_names
from tests.helpers.splat_scene import make_scene

OPTIONS = "--init-points 500 --threads 1"  # a small, polite job


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    return make_scene(tmp_path_factory.mktemp("scene"), n_views=6, size=24)


@pytest.fixture
def training(tessera):
    yield from addon_module(tessera, "training")


def configure(scene_dir, out_dir, steps: int, **kw):
    s = bpy.context.scene.tessera_train
    s.scene_dir, s.out_dir, s.steps, s.extra_args = str(scene_dir), str(out_dir), steps, OPTIONS
    for k, v in kw.items():
        setattr(s, k, v)


def operator(tessera):
    module = importlib.import_module(f"{tessera.__name__}.addon.operators.train_gaussians")
    return Modal(module.TESSERA_OT_train_gaussians)


@pytest.mark.slow
def test_modal_steps_until_done_and_imports_then_execute_resumes(tessera, training, scene_dir, tmp_path):
    configure(scene_dir, tmp_path / "out", steps=20)
    before = object_names()
    job = training.start(bpy.context)
    assert not bpy.ops.tessera.train_gaussians.poll(), "one job per scene"
    assert bpy.ops.tessera.cancel_job.poll()
    op = operator(tessera)
    assert op.event("MOUSEMOVE") == {"PASS_THROUGH"}
    while (result := op.event("TIMER")) == {"PASS_THROUGH"}:
        time.sleep(0.1)
    assert result == {"FINISHED"}, op.reports
    assert job.progress.fraction == 1.0 and job.progress.record["total"] == 20
    g = read_ply(tmp_path / "out" / "gaussians.ply")
    (name,) = object_names() - before
    assert len(bpy.data.objects[name].data.vertices) == len(g)
    assert op.reports[-1][0] == {"INFO"} and "trained" in op.reports[-1][1]
    assert bpy.ops.tessera.train_gaussians.poll() and not bpy.ops.tessera.cancel_job.poll()
    # The operator from a script blocks; the checkpoint is at step 20, so it only resumes and imports.
    assert bpy.ops.tessera.train_gaussians() == {"FINISHED"}
    assert len(object_names() - before) == 2


@pytest.mark.slow
def test_escape_stops_the_child_and_changes_nothing(tessera, training, scene_dir, tmp_path):
    configure(scene_dir, tmp_path / "out", steps=100_000)
    before = object_names()
    job = training.start(bpy.context)
    t0 = time.monotonic()
    while not job.progress.record and time.monotonic() - t0 < 60:  # let it really train
        assert training.tick(bpy.context).state is training.jobs.State.RUNNING, job.stderr
        time.sleep(0.1)
    assert job.progress.record, "the job printed no progress"
    op = operator(tessera)
    assert op.event("ESC") == {"CANCELLED"}
    assert gone(job.pid)
    assert op.reports[-1][0] == {"WARNING"} and "checkpoint" in op.reports[-1][1]
    assert object_names() == before and training.current_job(bpy.context.scene) is None
    assert bpy.ops.tessera.train_gaussians.poll()


def test_cancel_operator_stops_the_scenes_job(training, tmp_path):
    sleeper = training.jobs.Job([sys.executable, "-c", "import time; time.sleep(60)"], "sleeper",
                                cwd=tmp_path, request=training.jobs.TrainRequest(tmp_path, tmp_path))
    training.jobs.JOBS[training.key(bpy.context.scene)] = sleeper.start()
    assert not bpy.ops.tessera.train_gaussians.poll()
    assert bpy.ops.tessera.cancel_job() == {"FINISHED"}
    assert gone(sleeper.pid) and training.tick(bpy.context).state is training.jobs.State.CANCELLED
    assert not bpy.ops.tessera.cancel_job.poll()


def test_cli_failure_reaches_the_report(training, tmp_path):
    (tmp_path / "empty").mkdir()
    configure(tmp_path / "empty", tmp_path / "out", steps=5)
    before = object_names()
    with pytest.raises(RuntimeError, match="not a scene folder") as err:
        bpy.ops.tessera.train_gaussians()
    assert str(tmp_path / "empty") in str(err.value) and "Traceback" not in str(err.value)
    assert object_names() == before and training.current_job(bpy.context.scene) is None


@pytest.mark.parametrize("field,value,expect", [
    ("scene_dir", "", "choose a scene folder"), ("scene_dir", "/nonexistent/scene", "does not exist"),
    ("out_dir", "", "choose an output folder"),
    ("extra_args", "--seed '3", "cannot read the training options"),
])
def test_bad_settings_are_reported_before_starting(training, tmp_path, field, value, expect):
    configure(tmp_path, tmp_path / "out", steps=5)
    setattr(bpy.context.scene.tessera_train, field, value)
    with pytest.raises(RuntimeError, match=expect):
        bpy.ops.tessera.train_gaussians()
    assert training.current_job(bpy.context.scene) is None


def test_missing_interpreter_is_reported(training, tmp_path, extension_repo):
    configure(tmp_path, tmp_path / "out", steps=5)
    prefs = bpy.context.preferences.addons[extension_repo].preferences
    prefs.python = str(tmp_path / "no-python")
    try:
        with pytest.raises(RuntimeError, match="Python interpreter not found"):
            bpy.ops.tessera.train_gaussians()
    finally:
        prefs.python = ""


def test_command_line_has_the_preferred_device(training, tmp_path, extension_repo):
    configure(tmp_path, tmp_path / "out", steps=5)
    prefs = bpy.context.preferences.addons[extension_repo].preferences
    assert prefs.device == "cpu"
    argv = training.train_request(bpy.context).argv("py")
    assert argv[argv.index("--device") + 1] == "cpu"
    prefs.device = "cuda"
    try:
        argv = training.train_request(bpy.context).argv("py")
        assert argv[argv.index("--device") + 1] == "cuda"
        assert argv[-4:] == OPTIONS.split()  # the scene's own options last: they may override it
    finally:
        prefs.device = "cpu"


@pytest.mark.slow
def test_refine_cameras_moves_the_scene_cameras_and_keeps_the_originals(tessera, scene_dir, tmp_path):
    """Cameras imported from the scene, trained with Refine Cameras: each one sits at the pose
    core wrote to OUT/cameras, and its original pose is kept on the camera."""
    import numpy as np
    from pathlib import Path

    from core.cameras import opengl_from_cam_from_world
    from core.io.transforms import read_transforms
    from tests.addon.helpers import remove_objects

    before_names = object_names()
    assert bpy.ops.tessera.import_cameras(filepath=str(scene_dir)) == {"FINISHED"}
    cams = {o.name: o for o in bpy.context.scene.objects if o.type == "CAMERA" and o.name not in before_names}
    before = {n: np.array(o.matrix_world) for n, o in cams.items()}
    configure(scene_dir, tmp_path / "out", steps=40, refine_cameras=True)
    bpy.context.scene.tessera_train.extra_args = OPTIONS + " --pose-start 0"
    try:
        assert bpy.ops.tessera.train_gaussians() == {"FINISHED"}
        frames = read_transforms(tmp_path / "out" / "cameras" / "transforms.json")
        assert {Path(f.image_path).stem for f in frames} == set(cams)
        for f in frames:
            obj = cams[Path(f.image_path).stem]
            np.testing.assert_allclose(np.array(obj.matrix_world), opengl_from_cam_from_world(f.camera.cam_from_world),
                                       atol=1e-5)
            np.testing.assert_allclose(np.reshape(obj["tessera_original_matrix"], (4, 4)), before[obj.name], atol=1e-6)
        assert max(np.abs(np.array(o.matrix_world) - before[n]).max() for n, o in cams.items()) > 1e-4
    finally:
        bpy.context.scene.tessera_train.refine_cameras = False
        remove_objects(object_names() - before_names)


def test_random_background_checkbox_reaches_the_training_command(tessera, scene_dir, tmp_path):
    configure(scene_dir, tmp_path / "out", steps=5, random_background=True)
    try:
        req = bpy.context.scene.tessera_train.request()
        assert "--random-background" in req.argv("py")
    finally:
        bpy.context.scene.tessera_train.random_background = False
    assert "--random-background" not in bpy.context.scene.tessera_train.request().argv("py")
