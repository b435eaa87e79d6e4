"""The Blender side of Tessera (bpy only, thin): preferences, panels and operators.

Classes are registered in the order of ``classes`` and unregistered in reverse.
"""

import bpy

from . import panels, preferences

classes = (
    preferences.TESSERA_AP_preferences,
    panels.TESSERA_PT_main,
)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
