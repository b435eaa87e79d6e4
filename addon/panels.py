"""The sidebar tab "Tessera" in the 3D Viewport."""

import bpy


class TESSERA_PT_main(bpy.types.Panel):
    bl_label = "Tessera"
    bl_idname = "TESSERA_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Tessera"

    def draw(self, context):
        self.layout.label(text="Photos → cameras → Gaussians")
