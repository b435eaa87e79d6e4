"""The Blender side of Tessera (bpy only, thin): preferences, settings, panels and operators.

Classes are registered in the order of ``classes`` and unregistered in reverse.
"""

import bpy

from . import dataset, jobs, join_guard, panels, preferences, preview, properties
from .operators import (apply_gaussians_transform, cancel_job, cleanup_gaussians, environment,
                        export_gaussians, import_cameras, import_gaussians, merge_gaussians, reconstruct, register_gaussians,
                        render_dataset, train_gaussians)

classes = (
    preferences.TESSERA_AP_preferences,
    *properties.classes,
    preview.TESSERA_PG_preview,
    import_gaussians.TESSERA_OT_import_gaussians,
    import_cameras.TESSERA_OT_import_cameras,
    export_gaussians.TESSERA_OT_export_gaussians,
    train_gaussians.TESSERA_OT_train_gaussians,
    reconstruct.TESSERA_OT_reconstruct,
    cancel_job.TESSERA_OT_cancel_job,
    render_dataset.TESSERA_OT_render_dataset,
    register_gaussians.TESSERA_OT_register_gaussians,
    merge_gaussians.TESSERA_OT_merge_gaussians,
    apply_gaussians_transform.TESSERA_OT_apply_gaussians_transform,
    *cleanup_gaussians.classes,
    *environment.classes,
    panels.TESSERA_PT_main,
    panels.TESSERA_PT_reconstruct,
    panels.TESSERA_PT_train,
    panels.TESSERA_PT_render_dataset,
    panels.TESSERA_PT_gaussians,
)

MENUS = (
    (bpy.types.TOPBAR_MT_file_import, import_gaussians.menu_import),
    (bpy.types.TOPBAR_MT_file_import, import_cameras.menu_import),
    (bpy.types.TOPBAR_MT_file_export, export_gaussians.menu_export),
)


@bpy.app.handlers.persistent
def _cancel_jobs(*_):
    """A file is loaded: its scenes replace the ones the jobs were started for."""
    jobs.cancel_all()


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    properties.register()
    preview.register()
    join_guard.register()
    for menu, entry in MENUS:
        menu.append(entry)
    bpy.app.handlers.load_pre.append(_cancel_jobs)


def unregister():
    if _cancel_jobs in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_cancel_jobs)
    jobs.cancel_all()
    dataset.discard_all()
    for menu, entry in reversed(MENUS):
        menu.remove(entry)
    join_guard.unregister()
    preview.unregister()
    properties.unregister()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
