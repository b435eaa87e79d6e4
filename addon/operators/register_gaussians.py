"""Register Gaussians: align the selected splat object to the active one (a background job)."""

from __future__ import annotations

import bpy

from .. import registration
from ..gaussians_object import is_gaussians_object
from .job_operator import JobOperator


class TESSERA_OT_register_gaussians(JobOperator, bpy.types.Operator):
    """Move the selected Gaussians object onto the active one (FPFH + RANSAC + ICP on their splats)"""

    bl_idname = "tessera.register_gaussians"
    bl_label = "Register to Active"
    bl_options = {"REGISTER", "UNDO"}
    api = registration

    @classmethod
    def poll(cls, context):
        selected = [o for o in context.selected_objects if is_gaussians_object(o)]
        return (super().poll(context) and is_gaussians_object(context.active_object) and len(selected) == 2)
