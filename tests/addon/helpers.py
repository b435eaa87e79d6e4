"""Helpers for add-on tests: a Blender camera from an OpenCV camera, object bookkeeping, a
stand-in that drives a modal operator with fake events."""

from __future__ import annotations

import os
from types import SimpleNamespace

import bpy

from core.cameras import Camera
from datagen.blender import set_camera


def blender_camera(cam: Camera, name: str = "test_cam"):
    """A camera object reproducing ``cam`` and the scene's render size set to its image."""
    scene = bpy.context.scene
    obj = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    scene.collection.objects.link(obj)
    set_camera(scene, obj, cam)
    scene.render.resolution_percentage = 100
    bpy.context.view_layer.update()
    return scene, obj


def object_names() -> set[str]:
    return {o.name for o in bpy.data.objects}


def remove_objects(names) -> None:
    for name in names:
        obj = bpy.data.objects.get(name)
        if obj is not None:
            bpy.data.objects.remove(obj)


def select(active, *others) -> None:
    """Select exactly ``active`` and ``others``, ``active`` the active object."""
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    for o in (active, *others):
        o.select_set(True)
    bpy.context.view_layer.objects.active = active


def addon_module(tessera, name: str):
    """Generator for a fixture: the add-on's module ``name``; afterwards its jobs are
    cancelled and the objects the test created removed."""
    import importlib

    mod = importlib.import_module(f"{tessera.__name__}.addon.{name}")
    before = object_names()
    yield mod
    for job in list(mod.jobs.JOBS.values()):
        job.cancel()
    mod.jobs.JOBS.clear()
    remove_objects(object_names() - before)


class Modal:
    """An operator's methods on a stand-in instance, to drive ``modal`` with fake events."""

    def __init__(self, cls):
        self.cls, self._timer, self.reports = cls, None, []

    def __getattr__(self, name):
        value = getattr(self.cls, name)
        return value.__get__(self) if hasattr(value, "__get__") and callable(value) else value

    def report(self, kind, message):
        self.reports.append((kind, message))

    def event(self, kind: str):
        return self.cls.modal(self, bpy.context, SimpleNamespace(type=kind))


def gone(pid: int) -> bool:
    """Whether process ``pid`` no longer exists."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False
