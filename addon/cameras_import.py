"""Cameras without SfM: a COLMAP model or a transforms.json (nerfstudio / instant-ngp /
NeRF-synthetic) as Blender cameras and sparse points — the inverse of Render Dataset.

Everything is read first (``read_camera_source``, numpy only), so a bad file changes
nothing in the scene; then ``create_cameras`` makes one collection: a camera per frame
(``datagen.blender.pose_camera``: lens, sensor and shift from K, the pose; the photo as
the camera's background when it exists) and the points. The first camera's size and
pixel aspect become the scene's render settings. Lens distortion cannot be shown by a
Blender camera: it is dropped, and said.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..core.errors import TesseraError
from ..core.io.colmap_cameras import read_colmap_frames
from ..core.io.colmap_points import read_points3d
from ..core.io.scene import find_sparse
from ..core.io.transforms import Frame, read_transforms, transforms_files
from ..datagen.blender import pose_camera, set_camera

COLMAP_FILES = {f"{stem}{s}" for stem in ("cameras", "images", "points3D") for s in (".bin", ".txt")}


@dataclass
class CameraSource:
    name: str  # the collection's name
    frames: list[Frame]
    points: np.ndarray | None  # [P, 3] world positions, or None
    colors: np.ndarray | None  # [P, 3] uint8


def _is_model(d: Path) -> bool:
    return any((d / f"cameras{s}").is_file() for s in (".bin", ".txt"))


def _images_of_model(model_dir: Path) -> Path:
    """Where a model's image names point: SCENE/images for SCENE/sparse[/0], else beside it."""
    for scene in (model_dir.parent, model_dir.parent.parent):
        if (scene / "images").is_dir() and model_dir.is_relative_to(scene / "sparse"):
            return scene / "images"
    return model_dir.parent / "images" if (model_dir.parent / "images").is_dir() else model_dir


def _scene_name(model_dir: Path) -> str:
    """SCENE for SCENE/sparse/0 or SCENE/sparse, else the model folder's own name."""
    for d in (model_dir, model_dir.parent):
        if d.name == "sparse":
            return d.parent.name
    return model_dir.name


def _points(model_dir: Path | None):
    if model_dir is None or not any((model_dir / f"points3D{s}").is_file() for s in (".bin", ".txt")):
        return None, None
    return read_points3d(model_dir)


def read_camera_source(path: str | Path) -> CameraSource:
    """Frames and points of a transforms file, a scene folder or a COLMAP model folder (or a
    file inside one); ``TesseraError`` naming what cannot be read."""
    p = Path(bpy.path.abspath(str(path))) if str(path) else None
    if p is None:
        raise TesseraError("no file given: choose a transforms.json, a scene folder or a COLMAP model")
    if not p.exists():
        raise TesseraError("does not exist", p)
    if p.is_file() and p.name in COLMAP_FILES:
        p = p.parent
    if p.is_file():
        if p.suffix.lower() != ".json":
            raise TesseraError("not a transforms .json file or a COLMAP model file", p)
        frames, model = read_transforms(p), find_sparse(p.parent)
        return CameraSource(p.parent.name, frames, *_points(model))
    if _is_model(p):
        return CameraSource(_scene_name(p), read_colmap_frames(p, _images_of_model(p)), *_points(p))
    model = find_sparse(p)
    if transforms_files(p):
        return CameraSource(p.name, read_transforms(p), *_points(model))
    if model is not None:
        return CameraSource(p.name, read_colmap_frames(model, p / "images"), *_points(model))
    raise TesseraError("no transforms.json and no COLMAP model (cameras.bin/.txt) here", p)


def camera_object(frame: Frame, collection) -> bpy.types.Object:
    """A Blender camera reproducing ``frame``'s pinhole camera, its photo as background."""
    cam = frame.camera
    name = Path(frame.image_path).stem
    data = bpy.data.cameras.new(name)
    if Path(frame.image_path).is_file():
        data.show_background_images = True
        bg = data.background_images.new()
        bg.image = bpy.data.images.load(str(frame.image_path), check_existing=True)
    obj = bpy.data.objects.new(name, data)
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


def create_cameras(context, src: CameraSource) -> tuple[bpy.types.Collection, list[str]]:
    """The collection holding ``src``'s cameras and points; warnings for the report."""
    coll = bpy.data.collections.new(f"Tessera {src.name}")
    context.scene.collection.children.link(coll)
    objs = [camera_object(f, coll) for f in src.frames]
    if src.points is not None and len(src.points):
        point_cloud(f"{src.name} points", src.points, src.colors, coll)
    set_camera(context.scene, objs[0], src.frames[0].camera)
    context.scene.render.resolution_percentage = 100
    if context.scene.camera is None:
        context.scene.camera = objs[0]
    warnings = []
    distorted = sum(f.camera.has_distortion for f in src.frames)
    if distorted:
        warnings.append(f"{distorted} cameras have lens distortion, which Blender cameras cannot show: ignored")
    sizes = {(f.camera.width, f.camera.height) for f in src.frames}
    if len(sizes) > 1:
        warnings.append(f"{len(sizes)} image sizes: the render size is the first camera's "
                        "(each camera keeps its own as 'tessera_size')")
    return coll, warnings
