"""Ctrl+J on Gaussians objects, detected and fixed.

Blender's Join moves the joined objects' vertex positions into the active object's space
and copies every other attribute as it is: the splats' rotations, scales and SH colour stay
in their old object's frame — wrong for any joined object with another rotation or scale.

Every Gaussians object gets a frame id (``obj["tessera_frame"]``) stamped on its splats as an
INT point attribute, and the last world matrix seen for each id is remembered (on every
depsgraph update). When an object's geometry changes and it holds splats stamped with
another id, those splats came from a join: their rotations, log-scales and SH are carried
by ``active_from_joined = inv(M_active) · M_joined`` (``Gaussians.transformed``; positions
are Blender's already) and restamped. A console line says what was fixed.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core.gaussians import Gaussians

FRAME = "tessera_frame"  # object property and INT point attribute

_last_matrix: dict[int, np.ndarray] = {}  # frame id → world_from_object last seen


def new_frame_id() -> int:
    return 1 + max([int(o.get(FRAME, 0)) for o in bpy.data.objects] + list(_last_matrix) + [0])


def stamp(obj) -> None:
    """Give ``obj`` a frame id (if it has none) and stamp it on every splat."""
    if FRAME not in obj:
        obj[FRAME] = new_frame_id()
    mesh = obj.data
    attr = mesh.attributes.get(FRAME) or mesh.attributes.new(FRAME, "INT", "POINT")
    attr.data.foreach_set("value", np.full(len(mesh.vertices), int(obj[FRAME]), np.int32))
    _last_matrix[int(obj[FRAME])] = np.array(obj.matrix_world)


def frames_of(obj) -> np.ndarray:
    attr = obj.data.attributes.get(FRAME)
    out = np.full(len(obj.data.vertices), int(obj.get(FRAME, 0)), np.int32)
    if attr is not None and attr.data_type == "INT" and len(attr.data) == len(out):
        attr.data.foreach_get("value", out)
    return out


def _write_shape(obj, g: Gaussians, rows: np.ndarray) -> None:
    """Write the rotations, scales and SH of ``g`` into ``obj``'s splats ``rows``."""
    from .gaussians_object import _get, _set

    mesh = obj.data
    q = _get(mesh, "rotation", "value", 4)
    q[rows] = g.quats / np.linalg.norm(g.quats, axis=1, keepdims=True)
    _set(mesh, "rotation", "QUATERNION", "value", q)
    s = _get(mesh, "scale", "vector", 3)
    s[rows] = np.exp(g.log_scales)
    _set(mesh, "scale", "FLOAT_VECTOR", "vector", s)
    for k in range(g.sh.shape[1]):
        sh = _get(mesh, f"sh_{k}", "vector", 3)
        sh[rows] = g.sh[:, k]
        _set(mesh, f"sh_{k}", "FLOAT_VECTOR", "vector", sh)


def fix_joined(obj) -> int:
    """Carry the shapes of splats joined into ``obj`` from other frames; the count fixed."""
    from .gaussians_object import gaussians_from_object

    own = int(obj.get(FRAME, 0))
    frames = frames_of(obj)
    foreign = np.unique(frames[frames != own])
    if len(foreign) == 0:
        return 0
    g = gaussians_from_object(obj)
    fixed = 0
    for f in foreign:
        rows = np.flatnonzero(frames == f)
        M = _last_matrix.get(int(f))
        if M is None:
            print(f"Tessera: {obj.name}: {len(rows)} joined splats from an unknown object: shapes left as they were")
            continue
        rel = np.linalg.inv(np.array(obj.matrix_world)) @ M  # active_from_joined
        _write_shape(obj, g.subset(rows).transformed(rel, approximate=True), rows)
        fixed += len(rows)
    stamp(obj)
    if fixed:
        obj.data.update()
        print(f"Tessera: {obj.name}: {fixed} splats joined with Ctrl+J turned with their objects "
              "(rotations, scales, SH)")
    return fixed


@bpy.app.handlers.persistent
def on_depsgraph(scene, depsgraph) -> None:
    from .gaussians_object import is_gaussians_object

    for update in depsgraph.updates:
        obj = update.id.original if isinstance(update.id, bpy.types.Object) else None
        if obj is None or FRAME not in obj or not is_gaussians_object(obj):
            continue
        if update.is_updated_geometry and obj.mode != "EDIT":
            fix_joined(obj)
        _last_matrix[int(obj[FRAME])] = np.array(obj.matrix_world)


def register() -> None:
    bpy.app.handlers.depsgraph_update_post.append(on_depsgraph)


def unregister() -> None:
    if on_depsgraph in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(on_depsgraph)
