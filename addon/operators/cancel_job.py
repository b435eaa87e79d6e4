"""Cancel the scene's running job (its outputs so far stay, for resuming)."""

from __future__ import annotations

import bpy

from .. import training


class TESSERA_OT_cancel_job(bpy.types.Operator):
    """Stop the scene's background job; a training checkpoint is kept for resuming"""

    bl_idname = "tessera.cancel_job"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return context.scene is not None and training.current_job(context.scene) is not None

    def execute(self, context):
        training.cancel(context.scene)
        return {"FINISHED"}
