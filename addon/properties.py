"""Scene settings of the Train Gaussians section (``Scene.tessera_train``)."""

from __future__ import annotations

import shlex
from pathlib import Path

import bpy

from ..core.errors import TesseraError
from .jobs import TrainRequest


class TESSERA_PG_train(bpy.types.PropertyGroup):
    scene_dir: bpy.props.StringProperty(
        name="Scene", subtype="DIR_PATH",
        description="Scene folder: transforms.json or a COLMAP sparse/ model, and images")
    out_dir: bpy.props.StringProperty(
        name="Output", subtype="DIR_PATH",
        description="Where gaussians.ply and checkpoint.pt go (empty: work folder / scene name); "
                    "a checkpoint there is resumed")
    steps: bpy.props.IntProperty(name="Steps", default=30_000, min=1, description="Training steps")
    blocks: bpy.props.IntProperty(
        name="Blocks", default=1, min=1,
        description="Blockwise training: split the scene into K blocks (1: the whole scene at once)")
    workers: bpy.props.IntProperty(
        name="Workers", default=1, min=1, description="Blockwise training: worker processes on this machine")
    extra_args: bpy.props.StringProperty(
        name="Options", description="More options for 'python -m core train', e.g. --init-points 5000")

    def request(self, work_dir: str = "") -> TrainRequest:
        """The settings as a ``TrainRequest`` (absolute paths); ``TesseraError`` if incomplete."""
        if not self.scene_dir:
            raise TesseraError("choose a scene folder to train on")
        scene = Path(bpy.path.abspath(self.scene_dir))
        if not scene.is_dir():
            raise TesseraError("scene folder does not exist", scene)
        if self.out_dir:
            out = Path(bpy.path.abspath(self.out_dir))
        elif work_dir:
            out = Path(bpy.path.abspath(work_dir)) / scene.name
        else:
            raise TesseraError("choose an output folder (or a work folder in the preferences)")
        try:
            extra = tuple(shlex.split(self.extra_args))
        except ValueError as e:
            raise TesseraError(f"cannot read the training options {self.extra_args!r}: {e}") from None
        return TrainRequest(scene, out, self.steps, self.blocks, self.workers, extra)


classes = (TESSERA_PG_train,)


def register():
    bpy.types.Scene.tessera_train = bpy.props.PointerProperty(type=TESSERA_PG_train)


def unregister():
    del bpy.types.Scene.tessera_train
