"""Scene settings of the Train Gaussians section (``Scene.tessera_train``)."""

from __future__ import annotations

import shlex
from pathlib import Path

import bpy

from ..core.errors import TesseraError
from ..core.sfm.config import Method
from .jobs import TrainRequest
from .dataset import DatasetRequest
from .reconstruction import SfmRequest


def output_folder(out_dir: str, work_dir: str, name: str) -> Path:
    """The chosen output folder, else ``work_dir / name``; ``TesseraError`` if neither is set."""
    if out_dir:
        return Path(bpy.path.abspath(out_dir))
    if work_dir:
        return Path(bpy.path.abspath(work_dir)) / name
    raise TesseraError("choose an output folder (or a work folder in the preferences)")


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
    refine_cameras: bpy.props.BoolProperty(
        name="Refine Cameras", default=False,
        description="Optimise the camera poses with the Gaussians; when training ends, the scene's cameras "
                    "of the training photos move to the refined poses, those of held-out photos turn as they all "
                    "turned (the originals kept on the camera)")
    random_background: bpy.props.BoolProperty(
        name="Random Background", default=False,
        description="For photos with alpha (objects on transparent backgrounds): train on a random "
                    "background colour each step, so that the splats hold no haze of the background "
                    "colour where the photos are transparent")
    extra_args: bpy.props.StringProperty(
        name="Options", description="More options for 'python -m core train', e.g. --init-points 5000")

    def request(self, work_dir: str = "") -> TrainRequest:
        """The settings as a ``TrainRequest`` (absolute paths); ``TesseraError`` if incomplete."""
        if not self.scene_dir:
            raise TesseraError("choose a scene folder to train on")
        scene = Path(bpy.path.abspath(self.scene_dir))
        if not scene.is_dir():
            raise TesseraError("scene folder does not exist", scene)
        out = output_folder(self.out_dir, work_dir, scene.name)
        try:
            extra = tuple(shlex.split(self.extra_args))
        except ValueError as e:
            raise TesseraError(f"cannot read the training options {self.extra_args!r}: {e}") from None
        return TrainRequest(scene, out, self.steps, self.blocks, self.workers, extra, self.refine_cameras,
                            self.random_background)


# core's SfM methods for the menu, the default first
SFM_METHODS = [(m.value, m.value.title(), m.description) for m in sorted(Method, key=lambda m: m is not Method.ADAPTIVE)]


class TESSERA_PG_sfm(bpy.types.PropertyGroup):
    images_dir: bpy.props.StringProperty(name="Photos", subtype="DIR_PATH", description="Folder of photos")
    out_dir: bpy.props.StringProperty(
        name="Output", subtype="DIR_PATH",
        description="Scene folder to write (empty: work folder / photos folder name + _scene)")
    method: bpy.props.EnumProperty(name="Method", default=Method.ADAPTIVE.value, items=SFM_METHODS)
    priors: bpy.props.StringProperty(
        name="Priors", description="Position priors: a JSON file, 'exif', or empty for none")

    def request(self, work_dir: str = "") -> SfmRequest:
        if not self.images_dir:
            raise TesseraError("choose a folder of photos")
        images = Path(bpy.path.abspath(self.images_dir))
        if not images.is_dir():
            raise TesseraError("photo folder does not exist", images)
        out = output_folder(self.out_dir, work_dir, f"{images.name}_scene")
        priors = self.priors if self.priors in ("", "exif") else str(Path(bpy.path.abspath(self.priors)))
        return SfmRequest(images, out, self.method, priors)


class TESSERA_PG_dataset(bpy.types.PropertyGroup):
    out_dir: bpy.props.StringProperty(
        name="Output", subtype="DIR_PATH",
        description="Scene folder to write: images/, depth/, transforms.json, sparse/0 (empty: work folder / "
                    "scene name + _dataset); an earlier dataset there is replaced")
    cameras: bpy.props.EnumProperty(
        name="Cameras", default="ALL",
        items=[("ALL", "All Cameras", "Every camera of the scene"),
               ("COLLECTION", "Collection", "The cameras of one collection (and of its children)")])
    collection: bpy.props.PointerProperty(
        name="Collection", type=bpy.types.Collection, description="The collection whose cameras are rendered")
    use_scene_resolution: bpy.props.BoolProperty(
        name="Scene Resolution", default=True,
        description="Render at the scene's resolution and percentage (off: at the percentage below)")
    resolution_percentage: bpy.props.IntProperty(
        name="Resolution %", default=100, min=1, max=1000, subtype="PERCENTAGE",
        description="Percentage of the scene's resolution to render at")
    samples: bpy.props.IntProperty(
        name="Samples", default=0, min=0, description="Samples per pixel (0: the scene's own)")
    depth: bpy.props.BoolProperty(
        name="Depth", default=True, description="Also write each camera's z depth (OpenEXR, scene units)")

    def request(self, work_dir: str = "") -> DatasetRequest:
        """The settings as a ``DatasetRequest`` (absolute paths); ``TesseraError`` if incomplete."""
        out = output_folder(self.out_dir, work_dir, f"{bpy.path.clean_name(self.id_data.name)}_dataset")
        collection = None
        if self.cameras == "COLLECTION":
            if self.collection is None:
                raise TesseraError("choose the collection whose cameras to render")
            collection = self.collection.name
        pct = None if self.use_scene_resolution else self.resolution_percentage
        return DatasetRequest(out, collection, pct, self.samples, self.depth)


classes = (TESSERA_PG_train, TESSERA_PG_sfm, TESSERA_PG_dataset)


def register():
    bpy.types.Scene.tessera_train = bpy.props.PointerProperty(type=TESSERA_PG_train)
    bpy.types.Scene.tessera_sfm = bpy.props.PointerProperty(type=TESSERA_PG_sfm)
    bpy.types.Scene.tessera_dataset = bpy.props.PointerProperty(type=TESSERA_PG_dataset)


def unregister():
    del bpy.types.Scene.tessera_dataset
    del bpy.types.Scene.tessera_sfm
    del bpy.types.Scene.tessera_train
