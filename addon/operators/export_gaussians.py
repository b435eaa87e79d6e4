"""File > Export: the active Gaussians object as a 3DGS PLY, .splat or .spz, in world space."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
from bpy_extras.io_utils import ExportHelper

from ...core.errors import TesseraError
from ...core.io.gaussians_file import FILTER_GLOB, NAMES, SUFFIXES, write_gaussians_file
from ..gaussians_object import gaussians_from_object, is_gaussians_object
from ..transform import transform_gaussians


def export_gaussians(obj, path: str) -> list[str]:
    """Write ``obj``'s Gaussians, moved by its ``matrix_world``; warnings about what is approximated."""
    if not path:
        raise TesseraError(f"no file given: choose {NAMES}")
    if not is_gaussians_object(obj):
        name = getattr(obj, "name", "nothing")
        raise TesseraError(f"{name!r} is not a Gaussians object (select one, or import one first)")
    p = Path(bpy.path.abspath(path))
    if p.suffix.lower() not in SUFFIXES:
        raise TesseraError(f"unknown format: the file name must end in {', '.join(SUFFIXES)}", p)
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    T = np.array(obj.matrix_world)
    g, exact = transform_gaussians(gaussians_from_object(obj), T)
    write_gaussians_file(p, g)
    return [] if exact else [f"{obj.name}: scale not uniform (or mirrored), splat shapes approximated"]


class TESSERA_OT_export_gaussians(bpy.types.Operator, ExportHelper):
    """Export the active Gaussians object (with its transform) to a 3DGS PLY, .splat or .spz file"""

    bl_idname = "tessera.export_gaussians"
    bl_label = "Export Gaussians"

    filename_ext = ".ply"
    check_extension = None  # the suffix chooses the format: .ply, .splat or .spz
    filter_glob: bpy.props.StringProperty(default=FILTER_GLOB, options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return is_gaussians_object(context.active_object)

    def execute(self, context):
        try:
            warnings = export_gaussians(context.active_object, self.filepath)
        except (TesseraError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for message in warnings:
            self.report({"WARNING"}, message)
        self.report({"INFO"}, f"wrote {self.filepath}")
        return {"FINISHED"}


def menu_export(self, context):
    self.layout.operator(TESSERA_OT_export_gaussians.bl_idname, text="Gaussians (.ply, .splat, .spz)")
