"""Import Photos & Reconstruct: structure from motion as a background job, then cameras
and sparse points in the scene."""

from __future__ import annotations

import bpy

from .. import reconstruction
from .job_operator import JobOperator


class TESSERA_OT_reconstruct(JobOperator, bpy.types.Operator):
    """Recover the cameras of a folder of photos (structure from motion) and add them to the scene"""

    bl_idname = "tessera.reconstruct"
    bl_label = "Import Photos & Reconstruct"
    api = reconstruction
