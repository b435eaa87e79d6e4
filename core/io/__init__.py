"""File formats: 3DGS PLY, .splat, transforms.json, COLMAP models, scene folders."""
