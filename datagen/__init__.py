"""Synthetic datasets rendered headless with Blender (Cycles on the CPU).

- ``objects``: a corpus of procedural objects (>= 30 categories), many views each, with
  RGBA, metric depth, masks, cameras (transforms.json and COLMAP) and registration pairs.
- ``scene``: a procedural town seen from an aerial survey or a street-level drive, with
  noisy GPS-like position priors kept apart from the ground-truth cameras.

Run as ``python -m datagen ...`` (the bpy module) or
``blender --background --python datagen/render.py -- ...``. Importing this package
does not import bpy; only render workers do. datagen uses ``core``, never the reverse.
"""
