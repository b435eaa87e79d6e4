"""Tessera core: cameras, file formats and reconstruction, with no bpy.

The modules the add-on loads inside Blender (``cameras``, ``io``) need numpy only;
torch and pycolmap are imported inside the functions that use them.
"""

from .errors import TesseraError

__all__ = ["TesseraError"]
