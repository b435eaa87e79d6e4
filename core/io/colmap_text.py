"""COLMAP text models (cameras.txt, images.txt, points3D.txt) written with numpy alone, so
the add-on can write one inside Blender, where pycolmap is not loaded.

Formats as COLMAP documents them: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``; per image
``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` (the rotation and translation of
``cam_from_world``) followed by its 2D-point line (empty here: no tracks); per point
``POINT3D_ID X Y Z R G B ERROR TRACK[]`` (empty tracks, error 0).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..gaussians import quat_from_rotation
from .atomic import atomic_dir


def camera_model(c: Camera) -> tuple[str, list[float]]:
    """COLMAP model name and parameters of ``c``: PINHOLE, OPENCV or FULL_OPENCV as its
    distortion needs."""
    if not c.has_distortion:
        return "PINHOLE", [c.fx, c.fy, c.cx, c.cy]
    if c.dist[4] == 0:
        return "OPENCV", [c.fx, c.fy, c.cx, c.cy, *c.dist[:4]]
    return "FULL_OPENCV", [c.fx, c.fy, c.cx, c.cy, *c.dist, 0, 0, 0]


def camera_line(camera_id: int, c: Camera) -> str:
    """One cameras.txt line."""
    model, params = camera_model(c)
    return f"{camera_id} {model} {c.width} {c.height} " + " ".join(repr(float(p)) for p in params)


def image_lines(image_id: int, camera_id: int, name: str, cam_from_world: np.ndarray) -> str:
    q = quat_from_rotation(cam_from_world[:3, :3])
    q = -q if q[0] < 0 else q  # COLMAP writes qw >= 0
    t = cam_from_world[:3, 3]
    values = " ".join(repr(float(v)) for v in (*q, *t))
    return f"{image_id} {values} {camera_id} {name}\n\n"  # an empty second line: no 2D points


def write_colmap_text(model_dir: str | os.PathLike, frames, points: np.ndarray, colors: np.ndarray,
                      images_dir: str | os.PathLike) -> None:
    """Write ``frames`` (core.io.transforms.Frame: image path + camera) and ``points [P, 3]``
    with ``colors [P, 3]`` uint8 as a COLMAP text model, replacing ``model_dir`` atomically.
    Identical cameras share one camera id; image names are relative to ``images_dir``."""
    images_dir = Path(images_dir).resolve()
    cameras: dict[tuple, int] = {}
    camera_rows, image_rows = [], []
    for image_id, f in enumerate(frames, start=1):
        c = f.camera
        key = (c.width, c.height, *np.asarray(c.K).ravel(), *c.dist)
        if key not in cameras:
            cameras[key] = len(cameras) + 1
            camera_rows.append(camera_line(cameras[key], c))
        name = os.path.relpath(Path(f.image_path).resolve(), images_dir).replace(os.sep, "/")
        image_rows.append(image_lines(image_id, cameras[key], name, np.asarray(c.cam_from_world, np.float64)))
    point_rows = [f"{i} {x!r} {y!r} {z!r} {int(r)} {int(g)} {int(b)} 0.0"
                  for i, ((x, y, z), (r, g, b)) in enumerate(zip(np.asarray(points, np.float64).tolist(),
                                                                 np.asarray(colors).tolist()), start=1)]
    with atomic_dir(model_dir) as tmp:
        tmp = Path(tmp)
        (tmp / "cameras.txt").write_text("# Camera list: CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]\n"
                                         + "".join(r + "\n" for r in camera_rows))
        (tmp / "images.txt").write_text("# Image list: IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, then POINTS2D[]\n"
                                        + "".join(image_rows))
        (tmp / "points3D.txt").write_text("# 3D point list: POINT3D_ID X Y Z R G B ERROR TRACK[]\n"
                                          + "".join(r + "\n" for r in point_rows))
