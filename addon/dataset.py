"""Render Dataset's work (the operator is ``operators/render_dataset.py``): the scene's cameras rendered with the scene's own settings into a scene
folder that ``python -m core info`` and the trainer read::

    out/
      images/<camera>.png     colour (RGBA when the film is transparent)
      depth/<camera>.exr      camera-space z in scene units ("Z" channel), 0 where nothing is hit
      transforms.json         the cameras (NeRF axes, intrinsics from the Blender lens)
      sparse/0/               the same cameras as a COLMAP text model; points sample the meshes

Rendering and the per-view files are datagen's (``datagen.blender.render_active``); the
cameras come from the Blender camera data through ``core.cameras`` (``BlenderLens`` → K,
OpenGL → OpenCV pose). One camera per timer event (modal, Esc cancels); ``execute`` blocks
(scripts, background mode). Everything goes into a temporary folder beside the output,
moved into place only when complete, so a cancelled or failed run leaves nothing behind.
The scene settings a run changes (active camera, resolution percentage, samples, Z pass,
output image format) are put back when it ends.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ..core.cameras import BlenderLens, Camera, cam_from_world_from_opengl, intrinsics_from_blender_lens
from ..core.errors import TesseraError
from ..core.io import outdir
from ..core.io.atomic import atomic_dir
from ..core.io.transforms import Frame, write_transforms
from ..datagen.blender import render_active
from ..datagen.shapes import Mesh, surface_samples

POINTS = 20_000  # sparse points sampled on the meshes' surfaces (COLMAP points3D)
GREY = 128  # the points' colour (materials are not evaluated)


@dataclass
class DatasetRequest:
    """What one Render Dataset run does."""

    out_dir: Path  # scene folder to write (absolute); replaced if it holds an earlier dataset
    collection: str | None = None  # cameras of this collection (and its children); None: all of the scene
    resolution_percentage: int | None = None  # override of the scene's percentage; None: the scene's
    samples: int = 0  # samples per pixel (Cycles, EEVEE); 0: the scene's
    depth: bool = True  # write depth/<camera>.exr
    points: int = POINTS  # surface samples for sparse/0/points3D


class _Discarded(Exception):
    """Thrown into ``atomic_dir`` to take its failure path: remove the temporary folder."""


RUNS: dict[int, "DatasetRender"] = {}  # the run in progress per scene (its pointer)


def current_run(scene) -> "DatasetRender | None":
    return RUNS.get(scene.as_pointer())


def discard_all() -> None:
    """Discard every run in progress (the add-on unregisters)."""
    while RUNS:
        RUNS.popitem()[1].discard()


# --- cameras -----------------------------------------------------------------------------------------


def scene_cameras(scene, collection: str | None) -> list:
    """The camera objects to render, sorted by name; ``TesseraError`` if none or one is not perspective."""
    if collection is None:
        objects, where = scene.objects, f"scene {scene.name!r}"
    else:
        coll = bpy.data.collections.get(collection)
        if coll is None:
            raise TesseraError(f"collection {collection!r} does not exist")
        in_scene = {o.as_pointer() for o in scene.objects}
        objects = [o for o in coll.all_objects if o.as_pointer() in in_scene]
        where = f"collection {collection!r}"
    cameras = sorted((o for o in objects if o.type == "CAMERA"), key=lambda o: o.name)
    if not cameras:
        raise TesseraError(f"no cameras in {where}: add a camera to render a dataset")
    for obj in cameras:
        if obj.data.type != "PERSP":
            kind = {"ORTHO": "orthographic", "PANO": "panoramic"}.get(obj.data.type, obj.data.type)
            raise TesseraError(f"camera {obj.name!r} is {kind}, not perspective: only perspective (pinhole) "
                               "cameras can be written; change its type or leave it out")
    return cameras


def render_size(render) -> tuple[int, int]:
    """Width and height in pixels of what the scene renders (Blender's integer percentage)."""
    pct = render.resolution_percentage
    return render.resolution_x * pct // 100, render.resolution_y * pct // 100


def camera_of(scene, obj) -> Camera:
    """The pinhole camera (OpenCV) that renders exactly as ``obj`` does in ``scene`` now."""
    r, d = scene.render, obj.data
    w, h = render_size(r)
    lens = BlenderLens(d.lens, d.sensor_width, d.sensor_height, d.sensor_fit, d.shift_x, d.shift_y,
                       r.pixel_aspect_x, r.pixel_aspect_y)
    loc, rot, _ = obj.matrix_world.decompose()  # Blender renders a scaled camera without its scale
    world_from_cam_gl = np.array(Matrix.LocRotScale(loc, rot, None))
    return Camera(w, h, intrinsics_from_blender_lens(lens, w, h), cam_from_world_from_opengl(world_from_cam_gl))


def file_stems(cameras) -> list[str]:
    """File-safe, unique stems from the camera names."""
    stems, seen = [], set()
    for obj in cameras:
        stem = bpy.path.clean_name(obj.name)
        while stem in seen:
            stem += "_"
        seen.add(stem)
        stems.append(stem)
    return stems


# --- the scene -----------------------------------------------------------------------------------------


def samples_setting(scene):
    """(owner, attribute) of the render samples of the scene's engine, or None."""
    engine = scene.render.engine
    if engine == "CYCLES":
        return scene.cycles, "samples"
    if engine.startswith("BLENDER_EEVEE"):
        return scene.eevee, "taa_render_samples"
    return None


class SceneSettings:
    """The scene settings a run changes, recorded in the order they are put back."""

    def __init__(self, scene):
        r, im = scene.render, scene.render.image_settings
        self.values = [(scene, "camera"), (r, "resolution_percentage"), *((vl, "use_pass_z") for vl in
                                                                           scene.view_layers)]
        if samples_setting(scene) is not None:
            self.values.append(samples_setting(scene))
        media = ("media_type",) if hasattr(im, "media_type") else ()  # Blender 5: media type first
        self.values += [(im, name) for name in (*media, "file_format", "color_mode", "color_depth", "exr_codec")]
        self.values = [(owner, name, getattr(owner, name)) for owner, name in self.values]

    def restore(self) -> None:
        for owner, name, value in self.values:
            with contextlib.suppress(AttributeError, TypeError, ValueError, ReferenceError):
                setattr(owner, name, value)


def apply(scene, req: DatasetRequest) -> None:
    if req.resolution_percentage is not None:
        scene.render.resolution_percentage = req.resolution_percentage
    if req.samples > 0 and samples_setting(scene) is not None:
        setattr(*samples_setting(scene), req.samples)
    if req.depth:
        for vl in scene.view_layers:
            vl.use_pass_z = True


def surface_points(context, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points ``[n, 3]`` (world) on the renderable meshes' surfaces and their colours ``[n, 3]``."""
    depsgraph = context.evaluated_depsgraph_get()
    vertices, faces, offset = [], [], 0
    for obj in context.scene.objects:
        if obj.type != "MESH" or obj.hide_render or not obj.visible_get():
            continue
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        mesh.calc_loop_triangles()
        co = np.empty(3 * len(mesh.vertices))
        tris = np.empty(3 * len(mesh.loop_triangles), dtype=np.int64)
        mesh.vertices.foreach_get("co", co)
        mesh.loop_triangles.foreach_get("vertices", tris)
        M = np.array(evaluated.matrix_world)
        vertices.append(co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3])
        faces.append(tris.reshape(-1, 3) + offset)
        offset += len(mesh.vertices)
        evaluated.to_mesh_clear()
    if not faces or not sum(len(f) for f in faces) or n < 1:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    faces = np.concatenate(faces)
    mesh = Mesh(np.concatenate(vertices), faces, np.zeros(len(faces)))
    points, _ = surface_samples(mesh, n, np.random.default_rng(0))
    return points, np.full((n, 3), GREY, np.uint8)


# --- one run -------------------------------------------------------------------------------------------


RENDER_DATASET = "render-dataset"  # the output folder's owner (core.io.outdir's marker)


def check_output(out: Path) -> None:
    """New, empty or an earlier Render Dataset output: never a folder of other files (a user's
    own dataset with a transforms.json included), since the render replaces the folder."""
    if out.exists() and not out.is_dir():
        raise TesseraError("the output is a file, not a folder", out)
    outdir.check_output(out, RENDER_DATASET)


class DatasetRender:
    """One run: the cameras, the temporary folder they are rendered into, the frames so far."""

    def __init__(self, context, req: DatasetRequest):
        self.req, self.scene = req, context.scene
        self.cameras = scene_cameras(self.scene, req.collection)
        self.stems = file_stems(self.cameras)
        self.frames: list[Frame] = []
        check_output(req.out_dir)
        self._stack = contextlib.ExitStack()
        try:
            self.tmp = self._stack.enter_context(atomic_dir(req.out_dir)).resolve()
            for sub in ("images", "depth") if req.depth else ("images",):
                (self.tmp / sub).mkdir()
            outdir.write_marker(self.tmp, RENDER_DATASET)
        except OSError as e:
            self.discard()
            raise TesseraError(f"cannot write the output folder: {e.strerror or e}", req.out_dir) from None
        self.settings = SceneSettings(self.scene)
        apply(self.scene, req)

    @property
    def done(self) -> bool:
        return len(self.frames) == len(self.cameras)

    @property
    def fraction(self) -> float:
        return len(self.frames) / len(self.cameras)

    @property
    def status(self) -> str:
        if self.done:
            return f"{len(self.cameras)} cameras rendered"
        i = len(self.frames)
        return f"rendering camera {self.cameras[i].name!r} ({i + 1}/{len(self.cameras)})"

    def step(self) -> None:
        """Render the next camera; ``TesseraError`` if the render fails."""
        obj, stem = self.cameras[len(self.frames)], self.stems[len(self.frames)]
        self.scene.camera = obj
        png = self.tmp / "images" / f"{stem}.png"
        depth = self.tmp / "depth" / f"{stem}.exr" if self.req.depth else None
        try:
            render_active(self.scene, png, depth, None, self.tmp / ".passes",
                          alpha=self.scene.render.film_transparent)
        except RuntimeError as e:
            raise TesseraError(f"camera {obj.name!r}: {e}") from None
        self.frames.append(Frame(png, camera_of(self.scene, obj)))

    def commit(self, context) -> str:
        """Write transforms.json and sparse/0, move the folder into place; a message for the user."""
        self.settings.restore()
        write_transforms(self.tmp / "transforms.json", self.frames)
        message = f"rendered {len(self.frames)} cameras into {self.req.out_dir}"
        from ..core.io.colmap_text import write_colmap_text  # numpy only: fine inside Blender

        points, colors = surface_points(context, self.req.points)
        write_colmap_text(self.tmp / "sparse" / "0", self.frames, points, colors, self.tmp / "images")
        with contextlib.suppress(FileNotFoundError):
            (self.tmp / ".passes").rmdir()
        self._stack.close()  # moves the temporary folder into place
        return message

    def discard(self) -> None:
        """Remove the temporary folder and put the scene settings back."""
        if hasattr(self, "settings"):
            self.settings.restore()
        self._stack.__exit__(_Discarded, _Discarded(), None)


# --- the operator ---------------------------------------------------------------------------------------
