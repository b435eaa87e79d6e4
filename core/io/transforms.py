"""transforms.json in its flavours, read into OpenCV cameras and written back.

- NeRF-synthetic: ``transforms_{train,val,test}.json`` with ``camera_angle_x`` (optional
  ``camera_angle_y``), ``file_path`` often without extension, square pixels, principal
  point at the image centre.
- instant-ngp / nerfstudio: ``fl_x, fl_y, cx, cy, w, h`` and OpenCV distortion
  ``k1 k2 p1 p2 k3`` at the top level, any of them overridable per frame.
In both, ``transform_matrix`` is camera-to-world in OpenGL camera axes.

numpy only: the add-on imports this inside Blender.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cameras import (
    DIST_NAMES,
    Camera,
    cam_from_world_from_opengl,
    focal_from_fov,
    fov_from_focal,
    intrinsics,
    opengl_from_cam_from_world,
)
from ..errors import TesseraError
from .atomic import atomic_write_text
from .images import find_image, image_size

SPLITS = ("train", "val", "test")
_SUPPORTED_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL")


@dataclass
class Frame:
    """One image with its camera."""

    image_path: Path  # absolute path of the image file
    camera: Camera
    split: str = "train"  # "train", "val" or "test"

    @property
    def name(self) -> str:
        return self.image_path.name


def transforms_files(root: Path) -> list[tuple[Path, str | None]]:
    """The transforms files of a scene folder with their split (None: one file, all splits)."""
    if (root / "transforms.json").is_file():
        return [(root / "transforms.json", None)]
    found = [(root / f"transforms_{s}.json", s) for s in SPLITS]
    return [(p, s) for p, s in found if p.is_file()]


def read_transforms(path: str | os.PathLike) -> list[Frame]:
    """Frames of a transforms.json file, or of every transforms file in a scene folder."""
    path = Path(path)
    if path.is_dir():
        files = transforms_files(path)
        if not files:
            raise TesseraError("no transforms.json or transforms_{train,val,test}.json", path)
        return [f for p, split in files for f in read_transforms_file(p, split)]
    return read_transforms_file(path, None)


def read_json(path: Path, what: str = ""):
    """The JSON value of file ``path``; ``TesseraError`` naming it (and ``what`` it holds) if
    it cannot be read or parsed."""
    try:
        return json.loads(path.read_text())
    except OSError as e:
        raise TesseraError(f"cannot read{' ' + what if what else ''}: {e.strerror}", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TesseraError(f"{what + ' are not valid JSON' if what else 'invalid JSON'}: {e}", path) from None


def _load_json(path: Path) -> dict:
    meta = read_json(path)
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list) or not meta["frames"]:
        raise TesseraError("no 'frames' list (or it is empty)", path)
    return meta


def read_transforms_file(path: Path, split: str | None) -> list[Frame]:
    """Frames of one transforms file; ``split`` None means "train" unless a frame says."""
    meta = _load_json(path)
    frames = []
    for i, fr in enumerate(meta["frames"]):
        where = f"frame {i}"
        if not isinstance(fr, dict) or "file_path" not in fr or "transform_matrix" not in fr:
            raise TesseraError(f"{where} lacks 'file_path' or 'transform_matrix'", path)
        image = find_image(path.parent / fr["file_path"])
        if image is None:
            raise TesseraError(f"{where}: image {fr['file_path']!r} not found", path)
        c2w = _matrix(fr["transform_matrix"], f"{where} transform_matrix", path)
        w, h, K, dist = _frame_intrinsics(meta, fr, image, where, path)
        camera = Camera(w, h, K, cam_from_world_from_opengl(c2w), dist)
        frames.append(Frame(image.resolve(), camera, fr.get("split", split or "train")))
    return frames


def _matrix(value, what: str, path: Path) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TesseraError(f"{what} is not numeric", path) from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0, 0, 0, 1]])
    if m.shape != (4, 4):
        raise TesseraError(f"{what} has shape {m.shape}, expected 4x4", path)
    if not np.isfinite(m).all():
        raise TesseraError(f"{what} has non-finite values", path)
    R = m[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > 1e-3 or np.linalg.det(R) < 0:
        raise TesseraError(f"{what}: its 3x3 part is not a rotation (|RᵀR − I| = {err:.3g}, "
                           f"det {np.linalg.det(R):.3g})", path)
    return m


def _frame_intrinsics(meta: dict, fr: dict, image: Path, where: str, path: Path):
    """(width, height, K, dist) of a frame, its own keys overriding the file's."""
    get = lambda key: fr.get(key, meta.get(key))  # noqa: E731
    model = get("camera_model") or "OPENCV"
    if model not in _SUPPORTED_MODELS:
        raise TesseraError(f"{where}: camera_model {model!r} not supported (pinhole/OpenCV only)", path)
    w, h = get("w"), get("h")
    if w is None or h is None:
        w, h = image_size(image)
    values = {k: get(k) for k in ("fl_x", "fl_y", "cx", "cy", "camera_angle_x", "camera_angle_y")}
    values.update({k: get(k) or 0.0 for k in DIST_NAMES})
    try:
        values = {k: None if v is None else float(v) for k, v in values.items()}
        w, h = int(w), int(h)
    except (TypeError, ValueError):
        raise TesseraError(f"{where}: intrinsics are not numeric", path) from None
    fx = values["fl_x"] or (values["camera_angle_x"] and focal_from_fov(values["camera_angle_x"], w))
    if not fx:
        raise TesseraError(f"{where}: no focal length (fl_x or camera_angle_x)", path)
    fy = values["fl_y"] or (values["camera_angle_y"] and focal_from_fov(values["camera_angle_y"], h)) or fx
    cx = w / 2 if values["cx"] is None else values["cx"]
    cy = h / 2 if values["cy"] is None else values["cy"]
    dist = np.array([values[k] for k in DIST_NAMES])
    if not np.isfinite([fx, fy, cx, cy, *dist]).all() or fx <= 0 or fy <= 0:
        raise TesseraError(f"{where}: non-finite or non-positive intrinsics", path)
    return w, h, intrinsics(fx, fy, cx, cy), dist


def frames_to_json(frames: list[Frame], base: Path) -> dict:
    """instant-ngp/nerfstudio-style dict; shared intrinsics at the top when all agree."""
    def intr(c: Camera) -> dict:
        d = {"camera_model": "OPENCV", "w": c.width, "h": c.height, "fl_x": c.fx, "fl_y": c.fy,
             "cx": c.cx, "cy": c.cy}
        d.update({k: float(v) for k, v in zip(DIST_NAMES, c.dist)})
        return d

    per_frame = [intr(f.camera) for f in frames]
    shared = per_frame[0] if all(p == per_frame[0] for p in per_frame) else None
    meta = dict(shared) if shared else {}
    if shared:
        meta["camera_angle_x"] = fov_from_focal(frames[0].camera.fx, frames[0].camera.width)
    meta["frames"] = []
    for f, p in zip(frames, per_frame):
        entry = {} if shared else dict(p)
        entry["file_path"] = os.path.relpath(f.image_path, base).replace(os.sep, "/")
        entry["transform_matrix"] = opengl_from_cam_from_world(f.camera.cam_from_world).tolist()
        entry["split"] = f.split
        meta["frames"].append(entry)
    return meta


def write_transforms(path: str | os.PathLike, frames: list[Frame]) -> None:
    """Write ``frames`` as one transforms.json (paths relative to its folder), atomically."""
    path = Path(path)
    if not frames:
        raise TesseraError("no frames to write", path)
    meta = frames_to_json(frames, path.parent.resolve())
    atomic_write_text(path, json.dumps(meta, indent=2))
