"""Apply Transform to Splats: bake the object's transform into its Gaussians (SH included)."""

from __future__ import annotations

import bpy

from ..gaussians_object import apply_transform, is_gaussians_object


class TESSERA_OT_apply_gaussians_transform(bpy.types.Operator):
    """Move the active Gaussians object's splats by its transform (rotating shapes and view-dependent colour) and reset the transform"""

    bl_idname = "tessera.apply_gaussians_transform"
    bl_label = "Apply Transform to Splats"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return is_gaussians_object(context.active_object)

    def execute(self, context):
        obj = context.active_object
        if not apply_transform(obj):
            self.report({"WARNING"}, f"{obj.name}: scale not uniform (or mirrored), splat shapes approximated")
        self.report({"INFO"}, f"applied the transform of {obj.name} to its {len(obj.data.vertices)} splats")
        return {"FINISHED"}
