"""Train Gaussians on the scene's folder in a background job, then import the result."""

from __future__ import annotations

import bpy

from .. import training
from .job_operator import JobOperator


class TESSERA_OT_train_gaussians(JobOperator, bpy.types.Operator):
    """Train 3D Gaussians on the scene folder (resumes a checkpoint in the output folder)"""

    bl_idname = "tessera.train_gaussians"
    bl_label = "Train Gaussians"
    bl_options = {"REGISTER", "UNDO"}  # the import and the refined cameras' moves undo in one step
    api = training
