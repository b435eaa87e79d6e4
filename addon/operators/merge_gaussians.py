"""Merge Gaussians: the selected splat objects joined into one, each carried by its transform."""

from __future__ import annotations

import bpy

from ...core.errors import TesseraError
from ..gaussians_object import is_gaussians_object
from ..registration import merge_objects


class TESSERA_OT_merge_gaussians(bpy.types.Operator):
    """Join the selected Gaussians objects into one in world space (splat rotations, scales and colours follow each transform)"""

    bl_idname = "tessera.merge_gaussians"
    bl_label = "Merge Gaussians"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return sum(is_gaussians_object(o) for o in context.selected_objects) >= 2

    def execute(self, context):
        try:
            obj = merge_objects(context, list(context.selected_objects))
        except TesseraError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"merged into {obj.name}: {len(obj.data.vertices)} Gaussians")
        return {"FINISHED"}
