"""File > Import: a 3DGS PLY (SH degree 0–3), .splat or .spz file as a Gaussians object."""

from __future__ import annotations

import bpy
from bpy_extras.io_utils import ImportHelper

from ...core.errors import TesseraError
from ...core.io.gaussians_file import FILTER_GLOB
from ..display import prepare_scene
from ..gaussians_object import import_gaussians


class TESSERA_OT_import_gaussians(bpy.types.Operator, ImportHelper):
    """Import 3D Gaussians from a 3DGS PLY, .splat or .spz file"""

    bl_idname = "tessera.import_gaussians"
    bl_label = "Import Gaussians"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".ply"
    filter_glob: bpy.props.StringProperty(default=FILTER_GLOB, options={"HIDDEN"})

    def execute(self, context):
        try:
            obj = import_gaussians(context, self.filepath)
        except (TesseraError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"imported {len(obj.data.vertices)} Gaussians from {self.filepath}")
        changed = prepare_scene(context.scene)
        if changed:
            self.report({"INFO"}, changed)
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(TESSERA_OT_import_gaussians.bl_idname, text="Gaussians (.ply, .splat, .spz)")
