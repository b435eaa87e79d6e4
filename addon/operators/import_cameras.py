"""File > Import > Cameras: a COLMAP model or a transforms.json as Blender cameras and points."""

from __future__ import annotations

import bpy
from bpy_extras.io_utils import ImportHelper

from ...core.errors import TesseraError
from ..cameras_import import create_cameras, read_camera_source


class TESSERA_OT_import_cameras(bpy.types.Operator, ImportHelper):
    """Import cameras (and sparse points) from a transforms.json, a scene folder or a COLMAP model (pick any of its files)"""

    bl_idname = "tessera.import_cameras"
    bl_label = "Import Cameras"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: bpy.props.StringProperty(default="*.json;*.bin;*.txt", options={"HIDDEN"})

    def execute(self, context):
        try:
            src = read_camera_source(self.filepath)
        except (TesseraError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        coll, warnings = create_cameras(context, src)
        for w in warnings:
            self.report({"WARNING"}, w)
        n = len(src.points) if src.points is not None else 0
        self.report({"INFO"}, f"imported {len(src.frames)} cameras and {n} points into {coll.name!r}")
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(TESSERA_OT_import_cameras.bl_idname, text="Cameras (COLMAP, transforms.json)")
