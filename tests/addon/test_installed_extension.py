"""The extension as a user installs it: built with Blender's own extension tool, installed
from the zip into a user repository, enabled; from that installed copy the compute
environment is set up (a tiny requirements file, then an unknown pin that must fail and
leave the first environment usable), Reconstruct runs on the Herz-Jesus photos and Train
Gaussians for a few steps, and the result is imported. Nothing is written inside the
installed extension's folder meanwhile."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

import bpy
from tests.conftest import ROOT

REPO = "tessera_installed"
MODULE = f"bl_ext.{REPO}.tessera"
EXT_TOOL = Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"


def listing(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*")}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The built zip installed and enabled; yields (package folder, user folder)."""
    import addon_utils

    build = tmp_path_factory.mktemp("build")
    r = subprocess.run([sys.executable, str(EXT_TOOL), "build", "--source-dir", str(ROOT), "--output-dir",
                        str(build)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    (zip_path,) = build.glob("*.zip")
    repo_dir = Path(tempfile.mkdtemp(prefix="tessera-installed-"))
    repos = bpy.context.preferences.extensions.repos
    repos.new(name=REPO, module=REPO, custom_directory=str(repo_dir), source="USER")
    dont_write = sys.dont_write_bytecode
    sys.dont_write_bytecode = True  # Blender's own imports of the add-on: not what is tested
    assert bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo=REPO,
                                                    enable_on_install=True) == {"FINISHED"}
    assert MODULE in bpy.context.preferences.addons
    user = Path(bpy.utils.extension_path_user(MODULE, create=True))
    try:
        yield repo_dir / "tessera", user
    finally:
        addon_utils.disable(MODULE, default_set=True)
        for repo in list(repos):
            if repo.module == REPO:
                repos.remove(repo)
        sys.dont_write_bytecode = dont_write
        shutil.rmtree(repo_dir, ignore_errors=True)
        shutil.rmtree(user, ignore_errors=True)


def prefs():
    return bpy.context.preferences.addons[MODULE].preferences


@pytest.fixture
def own_scene():
    """A scene of the test's own as the context scene (its settings do not outlive the test)."""
    sc = bpy.data.scenes.new("installed_test")
    with bpy.context.temp_override(scene=sc, view_layer=sc.view_layers[0]):
        yield sc
    bpy.data.scenes.remove(sc)


@pytest.mark.slow
def test_installed_copy_sets_up_its_environment_and_runs_every_job(installed, own_scene, shared_data, tmp_path):
    package, user = installed
    assert (package / "requirements.lock").is_file(), "the lock file ships inside the build"
    assert not (package / "tests").exists() and not (package / ".venv").exists()
    before = listing(package)
    p = prefs()
    p.python, p.work_dir = "", str(tmp_path / "work")  # the installed copy's own preferences

    # 1. the compute environment, from a tiny requirements file
    (tmp_path / "tiny.txt").write_text("tqdm==4.67.1\n")
    p.requirements = str(tmp_path / "tiny.txt")
    setup = sys.modules[f"{MODULE}.addon.setup_env"]
    job = setup.start(bpy.context)
    seen = []
    while (outcome := setup.tick(bpy.context)).state is setup.jobs.State.RUNNING:
        if not seen or seen[-1] != job.progress.text:
            seen.append(job.progress.text)
        time.sleep(0.05)
    assert outcome.state is setup.jobs.State.DONE, outcome.message
    venv_python = user / "venv" / "bin" / "python"
    assert venv_python.is_file() and len(seen) >= 3, seen
    assert subprocess.run([str(venv_python), "-c", "import tqdm"]).returncode == 0
    assert bpy.ops.tessera.check_environment() == {"FINISHED"}
    found = sys.modules[f"{MODULE}.addon.operators.environment"].last_check
    assert found[0].startswith("Python 3.11") and str(venv_python.parent) in found[0]
    assert "torch is missing" in found[-1] and "Set up compute environment" in found[-1]  # the one-line fix

    # 2. an unknown pin: the pip message, and the first environment still works
    (tmp_path / "bad.txt").write_text("tqdm==0.0.0.999\n")
    p.requirements = str(tmp_path / "bad.txt")
    with pytest.raises(RuntimeError, match="No matching distribution found for tqdm==0.0.0.999"):
        bpy.ops.tessera.setup_environment()
    assert subprocess.run([str(venv_python), "-c", "import tqdm"]).returncode == 0
    assert not (user / "venv.partial").exists()

    # 3. the jobs, with an existing interpreter chosen (the project's) — as a user may
    p.python = sys.executable
    from benchmarks.datasets import downscale_photos

    objects, collections = set(bpy.data.objects.keys()), set(bpy.data.collections.keys())

    downscale_photos(shared_data / "strecha" / "Herz-Jesus-P8" / "images", tmp_path / "photos", 320)
    s = bpy.context.scene.tessera_sfm
    s.images_dir, s.out_dir, s.method = str(tmp_path / "photos"), str(tmp_path / "scene"), "incremental"
    assert bpy.ops.tessera.reconstruct() == {"FINISHED"}
    t = bpy.context.scene.tessera_train
    t.scene_dir, t.out_dir, t.steps = str(tmp_path / "scene"), str(tmp_path / "train"), 30
    names = set(bpy.data.objects.keys())
    assert bpy.ops.tessera.train_gaussians() == {"FINISHED"}
    new = [bpy.data.objects[n] for n in set(bpy.data.objects.keys()) - names]
    assert any("opacity" in o.data.attributes for o in new if o.type == "MESH"), "the trained model is imported"
    assert listing(package) == before, "nothing written inside the installed extension"
    jobs_root = tmp_path / "work" / ".tessera-jobs"
    assert jobs_root.is_dir() and not any(jobs_root.iterdir()), "empty job folders are removed"
    assert (user / "cache").is_dir()
    for name in set(bpy.data.objects.keys()) - objects:  # the cameras, points and splats made here
        bpy.data.objects.remove(bpy.data.objects[name])
    for name in set(bpy.data.collections.keys()) - collections:
        bpy.data.collections.remove(bpy.data.collections[name])
