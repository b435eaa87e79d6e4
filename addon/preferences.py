"""Add-on preferences: where the project's Python is, which device jobs use, work folder."""

import bpy

# The extension's package (``bl_ext.<repo>.tessera``), the key Blender stores preferences by.
ADDON_PACKAGE = __package__.rpartition(".")[0]


class TESSERA_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    python: bpy.props.StringProperty(
        name="Python interpreter",
        description="Python that runs Tessera's jobs (empty: the project's .venv)",
        subtype="FILE_PATH",
    )
    device: bpy.props.EnumProperty(
        name="Device",
        items=[("cpu", "CPU", "Run jobs on the CPU"), ("cuda", "CUDA", "NVIDIA GPU"),
               ("mps", "MPS", "Apple GPU")],
        default="cpu",
    )
    work_dir: bpy.props.StringProperty(
        name="Work folder",
        description="Default folder for reconstructions and trained models",
        subtype="DIR_PATH",
    )

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "python")
        layout.prop(self, "device")
        layout.prop(self, "work_dir")
