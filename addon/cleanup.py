"""Cleanup of a Gaussians object: crop with a box empty, select by opacity / size / distance
from the scene's cameras, delete the selection.

The selection is the mesh's vertex selection (one vertex a splat), so it shows in Edit
Mode and can be refined there by hand before Delete. Criteria are evaluated in world
space (the object's ``matrix_world`` applied); the numpy work is ``core.cleanup``.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core import cleanup
from ..core.errors import TesseraError
from ..core.gaussians import split_similarity
from .gaussians_object import gaussians_from_object, replace_gaussians

CRITERIA = (
    ("OPACITY", "Opacity below", "Splats fainter than the threshold (0–1)"),
    ("SCALE", "Size above", "Splats whose largest standard deviation exceeds the threshold (scene units)"),
    ("FAR", "Farther from cameras", "Splats farther than the threshold from every camera (background)"),
    ("NEAR", "Nearer to cameras", "Splats nearer than the threshold to a camera (floaters at the lens)"),
)


def _object_mode(obj) -> None:
    if obj.mode == "EDIT":
        obj.update_from_editmode()
        bpy.ops.object.mode_set(mode="OBJECT")


def world_means(obj) -> np.ndarray:
    """``[N, 3]`` the splat centres in world space."""
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    T = np.array(obj.matrix_world)
    return co.reshape(-1, 3).astype(np.float64) @ T[:3, :3].T + T[:3, 3]


def camera_centers(scene) -> np.ndarray:
    """``[C, 3]`` world positions of the scene's camera objects."""
    return np.array([np.array(o.matrix_world)[:3, 3] for o in scene.objects if o.type == "CAMERA"]).reshape(-1, 3)


def select_mask(obj, scene, criterion: str, threshold: float) -> np.ndarray:
    """``[N]`` the splats ``criterion`` picks at ``threshold`` (see ``CRITERIA``)."""
    _object_mode(obj)
    g = gaussians_from_object(obj)
    if criterion == "OPACITY":
        return cleanup.opacity_below(g, threshold)
    if criterion == "SCALE":
        s = split_similarity(np.array(obj.matrix_world))[1]  # world std = s × object std
        return cleanup.scale_above(g, threshold / s)
    centers = camera_centers(scene)
    if len(centers) == 0:
        raise TesseraError("the scene has no cameras to measure distances from")
    d = cleanup.nearest_camera_distance(world_means(obj), centers)
    return d > threshold if criterion == "FAR" else d < threshold


def box_mask(obj, box) -> np.ndarray:
    """``[N]`` True for splats inside the empty ``box`` (its cube display, any transform)."""
    if box is None or box.type != "EMPTY":
        raise TesseraError("select a box empty with the Gaussians object (Add Crop Box makes one)")
    size = box.empty_display_size
    world_from_box = np.array(box.matrix_world) @ np.diag([size, size, size, 1.0])
    return cleanup.inside_box(world_means(obj), world_from_box)


def set_selection(obj, mask: np.ndarray, extend: bool = False) -> int:
    """Select the splats of ``mask`` (added to the current selection when ``extend``); the count."""
    _object_mode(obj)
    verts = obj.data.vertices
    if extend:
        old = np.empty(len(verts), bool)
        verts.foreach_get("select", old)
        mask = mask | old
    verts.foreach_set("select", np.ascontiguousarray(mask, bool))
    obj.data.update()
    return int(mask.sum())


def selection(obj) -> np.ndarray:
    _object_mode(obj)
    out = np.empty(len(obj.data.vertices), bool)
    obj.data.vertices.foreach_get("select", out)
    return out


def delete(obj, mask: np.ndarray) -> int:
    """Remove the splats of ``mask`` from ``obj``; the number removed."""
    _object_mode(obj)
    n = int(mask.sum())
    if n:
        replace_gaussians(obj, gaussians_from_object(obj).subset(~mask))
    return n


def add_box(context, obj) -> bpy.types.Object:
    """A cube empty around the 1st–99th percentile of ``obj``'s splat centres (world), selected
    with ``obj`` (active) so that Crop can use it at once."""
    p = world_means(obj)
    if len(p) == 0:
        raise TesseraError(f"{obj.name} has no splats")
    lo, hi = np.percentile(p, 1, axis=0), np.percentile(p, 99, axis=0)
    box = bpy.data.objects.new(f"{obj.name} crop", None)
    box.empty_display_type = "CUBE"
    box.empty_display_size = 1.0
    box.location = tuple((lo + hi) / 2)
    box.scale = tuple(np.maximum((hi - lo) / 2, 1e-6))
    context.collection.objects.link(box)
    box.select_set(True)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    return box
