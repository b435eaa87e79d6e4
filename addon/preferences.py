"""Add-on preferences: the jobs' interpreter (or the compute environment), device, work folder."""

import bpy

from ..core.splat.choices import Device

# The extension's package (``bl_ext.<repo>.tessera``), the key Blender stores preferences by.
ADDON_PACKAGE = __package__.rpartition(".")[0]


class TESSERA_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    python: bpy.props.StringProperty(subtype="FILE_PATH", name="Python interpreter",
                                     description="Python that runs Tessera's jobs (empty: the project's .venv)")
    device: bpy.props.EnumProperty(
        name="Device",
        items=[(d.value, d.name, d.description) for d in Device],
        default=Device.CPU.value,
    )
    work_dir: bpy.props.StringProperty(
        name="Work folder",
        description="Default folder for reconstructions and trained models",
        subtype="DIR_PATH",
    )
    base_python: bpy.props.StringProperty(
        subtype="FILE_PATH", name="Base interpreter",
        description="Python 3.11 the compute environment is made from (empty: Blender's own)")
    requirements: bpy.props.StringProperty(
        subtype="FILE_PATH", name="Requirements",
        description="Pinned packages of the compute environment (empty: the requirements.lock shipped inside)")

    def draw(self, context):
        from .operators.environment import last_check
        from .setup_env import current_job

        layout = self.layout
        layout.prop(self, "python")
        layout.prop(self, "device")
        layout.prop(self, "work_dir")
        box = layout.box()
        box.label(text="Compute environment (used when no interpreter is chosen above)")
        box.prop(self, "base_python")
        box.prop(self, "requirements")
        row = box.row()
        row.operator("tessera.setup_environment", icon="CONSOLE")
        row.operator("tessera.check_environment", icon="CHECKMARK")
        job = current_job()
        if job is not None:
            box.progress(factor=job.progress.fraction, type="BAR", text=job.progress.text)
        for line in last_check:
            box.label(text=line)
