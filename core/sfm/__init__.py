"""Structure from motion: photos to a scene folder (``python -m core sfm``); see README.md."""
