"""The sidebar panels draw (with a recording stand-in for the layout) in every state."""

from __future__ import annotations

import importlib
import sys

import pytest

import bpy
from core.gaussians import Gaussians
from core.io.ply import write_ply
from tests.addon.helpers import object_names, remove_objects


class Layout:
    """Records the calls a panel makes; checks that every ``prop`` names a real property."""

    def __init__(self, log):
        self.log, self.enabled = log, True

    def __getattr__(self, name):
        def call(*args, **kw):
            if name == "prop":
                data, prop = args[0], args[1]
                assert prop.startswith("[") or prop in data.bl_rna.properties, prop
            if name in ("operator",):
                assert hasattr(bpy.ops.tessera, args[0].split(".")[1]), args[0]
            self.log.append((name, args, kw))
            return Layout(self.log)
        return call


def draw(panel_cls) -> list:
    log = []
    panel_cls.draw(type("P", (), {"layout": Layout(log)})(), bpy.context)
    return log


@pytest.fixture
def panels(tessera):
    return importlib.import_module(f"{tessera.__name__}.addon.panels")


def test_panels_draw_idle_running_and_with_gaussians(panels, tmp_path):
    training = importlib.import_module(panels.__name__.rpartition(".")[0] + ".training")
    names = [c[1][0] for c in draw(panels.TESSERA_PT_train) if c[0] == "operator"]
    assert names == ["tessera.train_gaussians"]
    job = training.jobs.Job([sys.executable, "-c", "import time; time.sleep(30)"], "sleeper",
                            request=training.jobs.TrainRequest(tmp_path, tmp_path))
    training.jobs.JOBS[training.key(bpy.context.scene)] = job.start()
    try:
        log = draw(panels.TESSERA_PT_train)
        assert [c[0] for c in log if c[0] in ("progress", "operator")] == ["progress", "operator"]
    finally:
        job.cancel()
        training.jobs.JOBS.clear()
    before = object_names()
    write_ply(tmp_path / "g.ply", Gaussians.random(5))
    bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "g.ply"))
    try:
        log = draw(panels.TESSERA_PT_gaussians)
        assert any(c[0] == "label" and "5 Gaussians" in c[2].get("text", "") for c in log)
        props = [c[1][1] for c in log if c[0] == "prop"]
        assert props[:4] == ["enabled", "sh_degree", "density", "size"]  # the sorted preview, on at import
        assert len(props) == 6  # and the render display's Density, Sigma
    finally:
        remove_objects(object_names() - before)
