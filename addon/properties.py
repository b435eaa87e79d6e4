"""Scene settings of the Train Gaussians section (``Scene.tessera_train``)."""

from __future__ import annotations

import shlex
from pathlib import Path

import bpy

from ..core.errors import TesseraError
from .jobs import TrainRequest
from .reconstruction import SfmRequest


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


class TESSERA_PG_sfm(bpy.types.PropertyGroup):
    images_dir: bpy.props.StringProperty(name="Photos", subtype="DIR_PATH", description="Folder of photos")
    out_dir: bpy.props.StringProperty(
        name="Output", subtype="DIR_PATH",
        description="Scene folder to write (empty: work folder / photos folder name + _scene)")
    method: bpy.props.EnumProperty(
        name="Method", default="adaptive",
        items=[("adaptive", "Adaptive", "Divide and conquer guided by global SfM (AdaSfM)"),
               ("incremental", "Incremental", "COLMAP's incremental mapper"),
               ("global", "Global", "GLOMAP's global mapper")])
    priors: bpy.props.StringProperty(
        name="Priors", description="Position priors: a JSON file, 'exif', or empty for none")

    def request(self, work_dir: str = "") -> SfmRequest:
        if not self.images_dir:
            raise TesseraError("choose a folder of photos")
        images = Path(bpy.path.abspath(self.images_dir))
        if not images.is_dir():
            raise TesseraError("photo folder does not exist", images)
        if self.out_dir:
            out = Path(bpy.path.abspath(self.out_dir))
        elif work_dir:
            out = Path(bpy.path.abspath(work_dir)) / f"{images.name}_scene"
        else:
            raise TesseraError("choose an output folder (or a work folder in the preferences)")
        priors = self.priors if self.priors in ("", "exif") else str(Path(bpy.path.abspath(self.priors)))
        return SfmRequest(images, out, self.method, priors)


classes = (TESSERA_PG_train, TESSERA_PG_sfm)


def register():
    bpy.types.Scene.tessera_train = bpy.props.PointerProperty(type=TESSERA_PG_train)
    bpy.types.Scene.tessera_sfm = bpy.props.PointerProperty(type=TESSERA_PG_sfm)


def unregister():
    del bpy.types.Scene.tessera_sfm
    del bpy.types.Scene.tessera_train
