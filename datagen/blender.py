"""The bpy side of rendering: an empty scene, Cycles on the CPU, meshes, lights, cameras, one render.

Runs in a render worker (``python -m datagen`` with the bpy module, or inside Blender).
Blender's world is Z-up; a camera object's ``matrix_world`` is camera-to-world in OpenGL
axes, converted from our OpenCV ``cam_from_world`` by ``core.cameras`` (the one edge).

The add-on reuses ``render_active`` and ``pose_camera`` inside Blender, where ``core`` is the
extension's sibling subpackage rather than a top-level package: ``_core_cameras`` finds it
either way, when a function needs it, never when this module loads.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import bpy
import numpy as np
from mathutils import Matrix

from .materials import MaterialSpec
from .shading import build_material
from .shapes import Mesh

if TYPE_CHECKING:
    from core.cameras import Camera


@dataclass
class RenderSettings:
    """How each view is rendered."""

    width: int  # pixels
    height: int  # pixels
    samples: int  # Cycles samples per pixel
    denoise: bool  # OpenImageDenoise on the result
    threads: int  # CPU threads for this worker (0: all)
    transparent: bool  # film_transparent: background alpha 0
    persistent: bool = False  # keep scene data between renders (many views of one big scene)


def reset_scene():
    """Blender's factory state without the default objects; returns the scene."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def configure(scene, s: RenderSettings) -> None:
    """Cycles on the CPU with ``s``; the depth pass on."""
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = s.samples
    denoise = s.denoise and can_denoise()
    scene.cycles.use_denoising = denoise
    if denoise:  # the accurate prefilter costs twice the render itself on a CPU
        scene.cycles.denoiser = "OPENIMAGEDENOISE"
        scene.cycles.denoising_prefilter = "FAST"
    scene.cycles.seed = 0
    scene.cycles.max_bounces = 4
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = s.width, s.height, 100
    r.film_transparent = s.transparent
    r.use_persistent_data = s.persistent
    if s.threads > 0:
        r.threads_mode, r.threads = "FIXED", s.threads
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_layers[0].use_pass_z = True


def can_denoise() -> bool:
    """Whether this Blender has OpenImageDenoise (some Linux distributions' builds do not);
    without it, renders are left noisy with a warning rather than failing."""
    import _cycles

    if getattr(_cycles, "with_openimagedenoise", True):
        return True
    global _WARNED
    if not _WARNED:
        print("datagen: this Blender has no OpenImageDenoise; rendering without denoising", file=sys.stderr)
        _WARNED = True
    return False


_WARNED = False


def add_mesh(scene, mesh: Mesh, materials: list[MaterialSpec], name: str, pass_index: int = 1):
    """A mesh object at the world origin (identity transform) with one material per part."""
    data = bpy.data.meshes.new(name)
    data.from_pydata(mesh.vertices.tolist(), [], mesh.faces.tolist())
    for i, spec in enumerate(materials):
        data.materials.append(build_material(spec, f"{name}.{i}"))
    data.polygons.foreach_set("material_index", np.clip(mesh.parts, 0, len(materials) - 1).astype(np.int32))
    data.update()
    obj = bpy.data.objects.new(name, data)
    obj.pass_index = pass_index
    scene.collection.objects.link(obj)
    return obj


def add_lights(scene, sky_rgb, sky_strength: float, sun_direction, sun_strength: float) -> None:
    """A uniform sky colour and one sun shining along ``sun_direction [3]`` (world, towards the ground)."""
    world = bpy.data.worlds.new("sky")
    if getattr(world, "node_tree", None) is None:
        world.use_nodes = True
    nodes = world.node_tree.nodes
    bg = nodes.get("Background") or nodes.new("ShaderNodeBackground")
    bg.inputs["Color"].default_value = (*map(float, sky_rgb), 1.0)
    bg.inputs["Strength"].default_value = float(sky_strength)
    scene.world = world
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = float(sun_strength)
    sun.data.angle = 0.05
    d = np.asarray(sun_direction, dtype=np.float64)
    # a light shines along its local -z
    z = -d / np.linalg.norm(d)
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    sun.matrix_world = Matrix(m.tolist())
    scene.collection.objects.link(sun)


def add_camera(scene):
    """The scene's camera object (posed later by ``set_camera``)."""
    obj = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    obj.data.clip_start, obj.data.clip_end = 0.01, 10000.0
    scene.collection.objects.link(obj)
    scene.camera = obj
    return obj


def _core_cameras():
    """``core.cameras``: the extension's sibling subpackage inside Blender, the top-level
    package in a render worker (``python -m datagen``)."""
    try:
        from ..core import cameras
    except ImportError:  # datagen is a top-level package here
        from core import cameras
    return cameras


def pose_camera(obj, camera: Camera):
    """The one OpenCV → Blender camera edge: ``obj``'s lens, sensor, shift and pose set so that
    it renders exactly ``camera`` (pinhole) at its size. Returns the ``BlenderLens`` (its
    pixel aspect belongs to the render settings: ``set_camera``)."""
    cameras = _core_cameras()
    lens = cameras.blender_lens_from_intrinsics(camera.K, camera.width, camera.height)
    data = obj.data
    data.lens, data.sensor_fit = lens.lens, lens.sensor_fit
    data.sensor_width, data.sensor_height = lens.sensor_width, lens.sensor_height
    data.shift_x, data.shift_y = lens.shift_x, lens.shift_y
    obj.rotation_mode = "QUATERNION"  # fewer float32 round-offs than an Euler triple
    obj.matrix_world = Matrix(cameras.opengl_from_cam_from_world(camera.cam_from_world).tolist())
    return lens


def set_camera(scene, obj, camera: Camera) -> None:
    """``pose_camera``, and the scene's render size and pixel aspect set to ``camera``'s."""
    lens = pose_camera(obj, camera)
    r = scene.render
    r.resolution_x, r.resolution_y = camera.width, camera.height
    r.pixel_aspect_x, r.pixel_aspect_y = lens.pixel_aspect_x, lens.pixel_aspect_y


def render(scene, color_path: Path, passes_path: Path | None, alpha: bool) -> None:
    """Render the scene: the colour-managed image to ``color_path`` (PNG) and every pass,
    linear, to ``passes_path`` (multilayer OpenEXR; None: no passes file). Raises
    RuntimeError if Blender fails."""
    bpy.ops.render.render(write_still=False)
    result = bpy.data.images["Render Result"]
    settings = scene.render.image_settings
    _set_format(settings, "PNG", multilayer=False)
    settings.color_mode, settings.color_depth = ("RGBA" if alpha else "RGB"), "8"
    result.save_render(str(color_path), scene=scene)
    if passes_path is not None:
        _set_format(settings, "OPEN_EXR_MULTILAYER", multilayer=True)
        settings.color_depth, settings.exr_codec = "32", "NONE"  # a temporary file: fast to write and read
        # Blender cannot write a multilayer EXR of non-square pixels (its parts' pixelAspectRatio
        # attributes conflict); the pixels are the same, so the passes file says square.
        r, aspect = scene.render, (scene.render.pixel_aspect_x, scene.render.pixel_aspect_y)
        r.pixel_aspect_x = r.pixel_aspect_y = 1.0
        try:
            result.save_render(str(passes_path), scene=scene)
        finally:
            r.pixel_aspect_x, r.pixel_aspect_y = aspect
    if not (color_path.is_file() and (passes_path is None or passes_path.is_file())):
        raise RuntimeError(f"Blender wrote no image to {color_path.parent}")


def _set_format(settings, file_format: str, multilayer: bool) -> None:
    if hasattr(settings, "media_type"):  # Blender 5: media type first, then the format
        settings.media_type = "MULTI_LAYER_IMAGE" if multilayer else "IMAGE"
    settings.file_format = file_format


def render_view(scene, obj, camera: Camera, color_path: Path, depth_path: Path, mask_path: Path | None,
                work_dir: Path) -> None:
    """Render ``camera``: colour PNG (RGBA when ``mask_path`` is given), metric depth EXR, mask PNG."""
    set_camera(scene, obj, camera)
    render_active(scene, color_path, depth_path, mask_path, work_dir, alpha=mask_path is not None)


def render_active(scene, color_path: Path, depth_path: Path | None, mask_path: Path | None, work_dir: Path,
                  alpha: bool) -> None:
    """Render the scene from its active camera with its settings as they are: colour PNG
    (RGBA when ``alpha``), metric depth EXR and mask PNG (each skipped when its path is None;
    depth needs the view layer's Z pass on). ``work_dir`` holds the passes file meanwhile."""
    from .outputs import metric_depth, read_passes, write_depth, write_mask

    passes_path = None
    if depth_path is not None or mask_path is not None:
        work_dir.mkdir(parents=True, exist_ok=True)
        passes_path = work_dir / f"{color_path.stem}.exr"
    try:
        render(scene, color_path, passes_path, alpha)
    except RuntimeError as e:
        raise RuntimeError(f"view {color_path.stem}: render failed: {e}") from None
    if passes_path is None:
        return
    passes = read_passes(passes_path)
    if depth_path is not None:
        write_depth(depth_path, metric_depth(passes["Depth"]))
    if mask_path is not None:
        write_mask(mask_path, passes["Alpha"])
    passes_path.unlink()
