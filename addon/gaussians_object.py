"""Gaussians ↔ a Blender mesh object: one vertex per splat, per-point attributes.

The object is in the world frame of the cameras (core's world is Blender's, Z-up), so an
imported object has an identity transform. Point attributes, all on the ``POINT`` domain:

- ``position`` — the means ``[N, 3]`` (object space)
- ``opacity``  FLOAT ``[N]`` in (0, 1) (sigmoid of the logit)
- ``scale``    FLOAT_VECTOR ``[N, 3]`` standard deviations, linear (exp of the log-scales)
- ``rotation`` QUATERNION ``[N, 4]`` unit wxyz
- ``color``    FLOAT_COLOR ``[N, 4]`` scene-linear RGBA: the DC colour (0.5 + C0·DC, read as
  sRGB and clamped to [0, 1]) converted to linear, alpha 1
- ``sh_0`` … ``sh_15`` FLOAT_VECTOR ``[N, 3]`` the raw SH coefficients (RGB), ``sh_0`` = DC

Everything is written with ``foreach_set``; no per-splat Python loops.
"""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ..core.errors import TesseraError
from ..core.gaussians import Gaussians
from ..core.io.gaussians_file import NAMES, read_gaussians_file
from . import display, join_guard, preview

MARKER = "tessera_gaussians"  # custom property on the object: the SH degree


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear (the IEC 61966-2-1 curve), any shape."""
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _set(mesh, name: str, kind: str, field: str, values: np.ndarray) -> None:
    attr = mesh.attributes.get(name) or mesh.attributes.new(name, kind, "POINT")
    attr.data.foreach_set(field, np.ascontiguousarray(values, dtype=np.float32).ravel())


def _get(mesh, name: str, field: str, width: int) -> np.ndarray:
    attr = mesh.attributes.get(name)
    if attr is None:
        raise KeyError(name)
    out = np.empty(len(attr.data) * width, dtype=np.float32)
    attr.data.foreach_get(field, out)
    return out.reshape(len(attr.data), width) if width > 1 else out


def mesh_from_gaussians(g: Gaussians, name: str) -> bpy.types.Mesh:
    """A point-only mesh holding ``g`` as attributes (see the module docstring)."""
    n = len(g)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", np.ascontiguousarray(g.means, dtype=np.float32).ravel())
    q = g.quats / np.maximum(np.linalg.norm(g.quats, axis=1, keepdims=True), 1e-12)
    _set(mesh, "opacity", "FLOAT", "value", g.opacities)
    _set(mesh, "scale", "FLOAT_VECTOR", "vector", g.scales)
    _set(mesh, "rotation", "QUATERNION", "value", q)
    rgb = srgb_to_linear(np.clip(g.base_colors, 0.0, 1.0))
    _set(mesh, "color", "FLOAT_COLOR", "color", np.concatenate([rgb, np.ones((n, 1))], axis=1))
    for k in range(g.sh.shape[1]):
        _set(mesh, f"sh_{k}", "FLOAT_VECTOR", "vector", g.sh[:, k])
    mesh.update()
    return mesh


def create_gaussians_object(context, g: Gaussians, name: str) -> bpy.types.Object:
    """Link a new Gaussians object (identity transform) to the active collection and select it."""
    obj = bpy.data.objects.new(name, mesh_from_gaussians(g, name))
    obj[MARKER] = g.sh_degree
    join_guard.stamp(obj)
    display.add_display(obj, len(g))
    preview.enable(obj)
    context.collection.objects.link(obj)
    for other in context.view_layer.objects:
        if other.select_get():
            other.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    return obj


def is_gaussians_object(obj) -> bool:
    if obj is None or obj.type != "MESH":
        return False
    names = obj.data.attributes.keys()
    return all(k in names for k in ("opacity", "scale", "rotation", "sh_0"))


def gaussians_from_object(obj) -> Gaussians:
    """The Gaussians stored in ``obj`` (object space; see ``transform.transform_gaussians``)."""
    mesh = obj.data
    n = len(mesh.vertices)
    means = np.empty(n * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", means)
    opacity = np.clip(_get(mesh, "opacity", "value", 1).astype(np.float64), 1e-7, 1 - 1e-7)
    k = 1
    while f"sh_{k}" in mesh.attributes and k < 16:
        k += 1
    k = max(d * d for d in range(1, 5) if d * d <= k)  # whole SH degrees only
    sh = np.stack([_get(mesh, f"sh_{i}", "vector", 3) for i in range(k)], axis=1)
    return Gaussians(
        means=means.reshape(n, 3),
        quats=_get(mesh, "rotation", "value", 4),
        log_scales=np.log(np.maximum(_get(mesh, "scale", "vector", 3), 1e-30)).astype(np.float32),
        opacity_logits=np.log(opacity / (1 - opacity)).astype(np.float32),
        sh=sh,
    )


def read_gaussians(path: str) -> Gaussians:
    """Gaussians from ``path`` by its suffix (.ply, .splat, .spz); raises ``TesseraError``."""
    if not path:
        raise TesseraError(f"no file given: choose {NAMES}")
    return read_gaussians_file(Path(bpy.path.abspath(path)))


def import_gaussians(context, path: str) -> bpy.types.Object:
    """Read ``path`` and create its object; nothing is created when reading fails."""
    g = read_gaussians(path)
    return create_gaussians_object(context, g, Path(path).stem or "Gaussians")


def apply_transform(obj) -> bool:
    """Move ``obj``'s splats by its ``matrix_world`` (means, rotations, scales and SH) and
    reset the matrix to identity: the object looks the same and its splats are now in
    world space. False when the matrix was not a similarity (then shapes are approximated)."""
    from mathutils import Matrix

    from .transform import transform_gaussians

    if obj.mode == "EDIT":
        obj.update_from_editmode()
    g, exact = transform_gaussians(gaussians_from_object(obj), np.array(obj.matrix_world))
    replace_gaussians(obj, g)
    obj.matrix_world = Matrix.Identity(4)
    return exact


def replace_gaussians(obj, g: Gaussians) -> None:
    """Give ``obj`` a new mesh holding ``g`` (object space), keeping its materials and
    modifiers; the old mesh is removed when nothing else uses it."""
    old = obj.data
    mesh = mesh_from_gaussians(g, old.name)
    for mat in old.materials:
        mesh.materials.append(mat)
    obj.data = mesh
    if old.users == 0:
        bpy.data.meshes.remove(old)
    obj[MARKER] = g.sh_degree
    join_guard.stamp(obj)
