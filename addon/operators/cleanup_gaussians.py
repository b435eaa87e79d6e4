"""Cleanup operators for a Gaussians object: Add Crop Box, Crop, Select Splats, Delete Selected.

Thin: the masks and edits are ``addon.cleanup``; every operator is undoable and reports
its counts.
"""

from __future__ import annotations

import bpy

from ...core.errors import TesseraError
from .. import cleanup
from ..gaussians_object import is_gaussians_object


def _active_gaussians(context):
    return context.active_object if is_gaussians_object(context.active_object) else None


class GaussiansOperator:
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _active_gaussians(context) is not None

    def execute(self, context):
        try:
            message = self.run(context, context.active_object)
        except TesseraError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        return {"FINISHED"}


class TESSERA_OT_add_crop_box(GaussiansOperator, bpy.types.Operator):
    """Add a box empty around the active Gaussians object's splats, to move and scale, then Crop"""

    bl_idname = "tessera.add_crop_box"
    bl_label = "Add Crop Box"

    def run(self, context, obj) -> str:
        box = cleanup.add_box(context, obj)
        return f"added {box.name}: move and scale it, then Crop"


class TESSERA_OT_crop_gaussians(GaussiansOperator, bpy.types.Operator):
    """Keep the active Gaussians object's splats inside (or outside) the selected box empty"""

    bl_idname = "tessera.crop_gaussians"
    bl_label = "Crop to Box"

    keep: bpy.props.EnumProperty(name="Keep", items=(("INSIDE", "Inside", "Delete the splats outside the box"),
                                                      ("OUTSIDE", "Outside", "Delete the splats inside the box")))
    box: bpy.props.StringProperty(name="Box", description="The box empty (default: the selected empty)")

    def run(self, context, obj) -> str:
        box = bpy.data.objects.get(self.box) if self.box else next(
            (o for o in context.selected_objects if o.type == "EMPTY"), None)
        inside = cleanup.box_mask(obj, box)
        n = len(inside)
        removed = cleanup.delete(obj, ~inside if self.keep == "INSIDE" else inside)
        return f"{obj.name}: kept {n - removed} of {n} splats ({removed} removed)"


class TESSERA_OT_select_gaussians(GaussiansOperator, bpy.types.Operator):
    """Select the active Gaussians object's splats by opacity, size or distance from the cameras"""

    bl_idname = "tessera.select_gaussians"
    bl_label = "Select Splats"

    criterion: bpy.props.EnumProperty(name="Criterion", items=cleanup.CRITERIA)
    threshold: bpy.props.FloatProperty(name="Threshold", default=0.05, min=0.0)
    extend: bpy.props.BoolProperty(name="Extend", description="Add to the current selection")

    def run(self, context, obj) -> str:
        mask = cleanup.select_mask(obj, context.scene, self.criterion, self.threshold)
        n = cleanup.set_selection(obj, mask, self.extend)
        return f"{obj.name}: {n} of {len(mask)} splats selected ({int(mask.sum())} by this criterion)"


class TESSERA_OT_delete_gaussians(GaussiansOperator, bpy.types.Operator):
    """Delete the selected splats of the active Gaussians object"""

    bl_idname = "tessera.delete_gaussians"
    bl_label = "Delete Selected Splats"

    def run(self, context, obj) -> str:
        mask = cleanup.selection(obj)
        removed = cleanup.delete(obj, mask)
        return f"{obj.name}: deleted {removed} splats, {len(mask) - removed} left"


classes = (TESSERA_OT_add_crop_box, TESSERA_OT_crop_gaussians, TESSERA_OT_select_gaussians,
           TESSERA_OT_delete_gaussians)
