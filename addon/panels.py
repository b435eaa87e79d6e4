"""The sidebar tab "Tessera" in the 3D Viewport: Train Gaussians and Gaussians sections."""

import bpy

from . import training
from .dataset import current_run
from .gaussians_object import is_gaussians_object


def draw_job(layout, job, operator: str, icon: str) -> None:
    """The run button, or the running job's progress and a cancel button."""
    if job is None:
        layout.operator(operator, icon=icon)
        return
    layout.progress(factor=job.progress.fraction, type="BAR", text=job.progress.text)
    layout.operator("tessera.cancel_job", icon="CANCEL")


class SidebarPanel:
    """Where every Tessera panel lives: the 3D viewport's sidebar, tab "Tessera"."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Tessera"


class TESSERA_PT_main(SidebarPanel, bpy.types.Panel):
    bl_label = "Tessera"
    bl_idname = "TESSERA_PT_main"

    def draw(self, context):
        self.layout.label(text="Photos → cameras → Gaussians")


def settings_column(layout, settings, job, names):
    """A column of ``settings``' properties ``names``, greyed out while ``job`` runs."""
    col = layout.column()
    col.enabled = job is None
    for name in names:
        col.prop(settings, name)
    return col


class TESSERA_PT_reconstruct(SidebarPanel, bpy.types.Panel):
    bl_label = "Import Photos & Reconstruct"
    bl_idname = "TESSERA_PT_reconstruct"
    bl_parent_id = "TESSERA_PT_main"

    def draw(self, context):
        layout, job = self.layout, training.current_job(context.scene)
        settings_column(layout, context.scene.tessera_sfm, job, ("images_dir", "out_dir", "method", "priors"))
        draw_job(layout, job, "tessera.reconstruct", "CAMERA_DATA")


class TESSERA_PT_train(SidebarPanel, bpy.types.Panel):
    bl_label = "Train Gaussians"
    bl_idname = "TESSERA_PT_train"
    bl_parent_id = "TESSERA_PT_main"

    def draw(self, context):
        layout, settings = self.layout, context.scene.tessera_train
        job = training.current_job(context.scene)
        col = settings_column(layout, settings, job, ("scene_dir", "out_dir", "steps"))
        row = col.row(align=True)
        row.prop(settings, "blocks")
        row.prop(settings, "workers")
        col.prop(settings, "refine_cameras")
        col.prop(settings, "random_background")
        col.prop(settings, "extra_args")
        draw_job(layout, job, "tessera.train_gaussians", "PLAY")


class TESSERA_PT_render_dataset(SidebarPanel, bpy.types.Panel):
    bl_label = "Render Dataset"
    bl_idname = "TESSERA_PT_render_dataset"
    bl_parent_id = "TESSERA_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout, settings = self.layout, context.scene.tessera_dataset
        run = current_run(context.scene)
        col = layout.column()
        col.enabled = run is None
        col.prop(settings, "out_dir")
        col.prop(settings, "cameras")
        if settings.cameras == "COLLECTION":
            col.prop(settings, "collection")
        col.prop(settings, "use_scene_resolution")
        if not settings.use_scene_resolution:
            col.prop(settings, "resolution_percentage")
        row = col.row(align=True)
        row.prop(settings, "samples")
        row.prop(settings, "depth")
        if run is None:
            layout.operator("tessera.render_dataset", icon="RENDER_STILL")
        else:
            layout.progress(factor=run.fraction, type="BAR", text=f"{run.status} (Esc cancels)")


class TESSERA_PT_gaussians(SidebarPanel, bpy.types.Panel):
    bl_label = "Gaussians"
    bl_idname = "TESSERA_PT_gaussians"
    bl_parent_id = "TESSERA_PT_main"

    def draw(self, context):
        layout = self.layout
        row = layout.row(align=True)
        row.operator("tessera.import_gaussians", text="Import", icon="IMPORT")
        row.operator("tessera.export_gaussians", text="Export", icon="EXPORT")
        row = layout.row(align=True)
        row.operator("tessera.register_gaussians", icon="SNAP_ON")
        row.operator("tessera.merge_gaussians", text="Merge", icon="AUTOMERGE_ON")
        job = training.current_job(context.scene)
        if job is not None and job.label.startswith("registration"):
            layout.progress(factor=job.progress.fraction, type="BAR", text=job.progress.text)
        obj = context.active_object
        if not is_gaussians_object(obj):
            return
        layout.label(text=f"{len(obj.data.vertices)} Gaussians, SH degree {obj.get('tessera_gaussians', 0)}")
        layout.operator("tessera.apply_gaussians_transform", icon="OBJECT_ORIGIN")
        pv = obj.tessera_preview
        col = layout.column(align=True)
        col.prop(pv, "enabled", text="Sorted Preview", icon="SHADING_RENDERED")
        if pv.enabled:
            col.prop(pv, "sh_degree")
            col.prop(pv, "density")
            col.prop(pv, "size")
        col = layout.column(align=True)
        col.label(text="Cleanup")
        row = col.row(align=True)
        row.operator("tessera.add_crop_box", text="Crop Box", icon="CUBE")
        row.operator("tessera.crop_gaussians", text="Crop", icon="SELECT_INTERSECT").keep = "INSIDE"
        row = col.row(align=True)
        row.operator_menu_enum("tessera.select_gaussians", "criterion", text="Select", icon="RESTRICT_SELECT_OFF")
        row.operator("tessera.delete_gaussians", text="Delete", icon="TRASH")
        mod = obj.modifiers.get("Tessera Gaussians")
        if mod is not None and mod.node_group is not None:
            for item in mod.node_group.interface.items_tree:
                if getattr(item, "in_out", None) == "INPUT" and item.socket_type == "NodeSocketFloat":
                    layout.prop(mod, f'["{item.identifier}"]', text=item.name)
