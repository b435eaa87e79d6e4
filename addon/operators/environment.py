"""Preferences → Set up compute environment (a background job) and Check environment."""

from __future__ import annotations

import bpy

from ...core.errors import TesseraError
from .. import setup_env
from .job_operator import JobOperator

last_check: list[str] = []  # what Check environment found, shown in the preferences


class TESSERA_OT_setup_environment(JobOperator, bpy.types.Operator):
    """Create Tessera's own Python environment under the extension's user folder and install its pinned packages"""

    bl_idname = "tessera.setup_environment"
    bl_label = "Set up Compute Environment"
    api = setup_env

    @classmethod
    def poll(cls, context):
        return setup_env.current_job() is None


class TESSERA_OT_check_environment(bpy.types.Operator):
    """Show the interpreter Tessera's jobs run, its torch / pycolmap / numba versions and torch's device"""

    bl_idname = "tessera.check_environment"
    bl_label = "Check Environment"

    def execute(self, context):
        try:
            lines = setup_env.check(context)
        except TesseraError as e:
            last_check[:] = [str(e)]
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        last_check[:] = lines
        for line in lines[:-1]:
            self.report({"INFO"}, line)
        self.report({"INFO"} if lines[-1] == "ready" else {"WARNING"}, lines[-1])
        return {"FINISHED"}


classes = (TESSERA_OT_setup_environment, TESSERA_OT_check_environment)
