"""Tessera, a Blender extension: photos → cameras → 3D Gaussians, shown in Blender.

Blender loads this folder as the package ``bl_ext.<repository>.tessera``; everything
Blender-specific lives in ``addon/`` and is imported only when the extension registers,
so importing the package outside Blender costs nothing.
"""


def register():
    from .addon import register as _register

    _register()


def unregister():
    from .addon import unregister as _unregister

    _unregister()
