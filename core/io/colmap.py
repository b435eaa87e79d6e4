"""COLMAP sparse models (binary or text) through pycolmap, converted to and from cameras.

Job process only: pycolmap is imported inside the functions, never inside Blender.
COLMAP's image coordinates put the centre of the top-left pixel at (0.5, 0.5), and
``cam_from_world`` is in OpenCV axes, exactly the internal convention.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cameras import Camera, intrinsics
from ..errors import TesseraError
from .atomic import atomic_dir
from .transforms import Frame


@dataclass
class SparseModel:
    """Cameras and sparse points of a COLMAP model."""

    frames: list[Frame]  # registered images, in image-id order
    points: np.ndarray  # [P, 3] world positions
    colors: np.ndarray  # [P, 3] uint8 RGB


def pinhole(model: str, p: np.ndarray, where: str, path=None) -> tuple[np.ndarray, np.ndarray]:
    """(K, dist [5]) of a pinhole-family COLMAP camera (``model`` by name, parameters ``p``);
    ``TesseraError`` for other models. numpy only (the add-on's reader uses it too)."""
    p = np.asarray(p, dtype=np.float64)
    dist = np.zeros(5)
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        dist[: len(p) - 3] = p[3:]
        return intrinsics(p[0], p[0], p[1], p[2]), dist
    if model in ("PINHOLE", "OPENCV"):
        dist[: len(p) - 4] = p[4:]
        return intrinsics(*p[:4]), dist
    if model == "FULL_OPENCV" and not np.any(p[9:]):
        dist[:4], dist[4] = p[4:8], p[8]
        return intrinsics(*p[:4]), dist
    raise TesseraError(f"{where}: model {model} not supported (pinhole/OpenCV only)", path)


def _camera_params(cam) -> tuple[np.ndarray, np.ndarray]:
    """(K, dist[5]) of a pycolmap camera; raises for models that are not pinhole/OpenCV."""
    return pinhole(cam.model.name, cam.params, f"camera {cam.camera_id}")


_CAMERA_PARAMS = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8, 5: 8, 6: 12, 7: 5, 8: 4, 9: 5, 10: 12}  # COLMAP model id -> params
_TEXT_FIELDS = {"cameras.txt": 5, "images.txt": 10, "points3D.txt": 8}


def _walk_binary(name: str, data: bytes) -> bool:
    """Whether ``data`` is exactly the records its count declares (COLMAP's binary layout)."""
    if len(data) < 8:
        return False
    n, o = int.from_bytes(data[:8], "little"), 8
    u64 = lambda at: int.from_bytes(data[at:at + 8], "little")  # noqa: E731
    for _ in range(n):
        if name == "cameras.bin":
            model = int.from_bytes(data[o + 4:o + 8], "little")
            if model not in _CAMERA_PARAMS:
                return False
            o += 24 + 8 * _CAMERA_PARAMS[model]
        elif name == "images.bin":
            end = data.find(b"\0", o + 64)
            if end < 0:
                return False
            o = end + 1 + 8 + 24 * u64(end + 1)
        else:  # points3D.bin
            o += 51 + 8 * u64(o + 43)
        if o > len(data):
            return False
    return o == len(data)


def suspect_file(model_dir: Path) -> Path | None:
    """A file of the model that cannot be right, by a cheap look at each: a binary file that
    is not exactly the records it declares, a text line with too few fields. None if all look sound."""
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        p = model_dir / name
        if p.is_file() and not _walk_binary(name, p.read_bytes()):
            return p
    for name, fields in _TEXT_FIELDS.items():
        p = model_dir / name
        if p.is_file():
            lines = [ln for ln in p.read_text(errors="replace").splitlines() if not ln.startswith("#")]
            rows = lines[::2] if name == "images.txt" else lines  # images.txt: each image's 2D points follow it
            if any(ln.strip() and len(ln.split()) < fields for ln in rows):
                return p
    return None


def read_colmap(model_dir: str | os.PathLike, images_dir: str | os.PathLike | None = None) -> SparseModel:
    """Read a COLMAP model folder (cameras/images/points3D, .bin or .txt)."""
    import pycolmap

    model_dir = Path(model_dir)
    if not any((model_dir / f"cameras{s}").is_file() for s in (".bin", ".txt")):
        raise TesseraError("not a COLMAP model (no cameras.bin or cameras.txt)", model_dir)
    bad = suspect_file(model_dir)  # before pycolmap: a truncated points3D.bin costs it minutes
    if bad is not None:
        raise TesseraError("cannot read COLMAP model: the file is truncated or corrupt", bad)
    try:
        rec = pycolmap.Reconstruction(str(model_dir))
    except Exception as e:  # pycolmap raises plain exceptions for corrupt models
        raise TesseraError(f"cannot read COLMAP model: {e}".strip(), model_dir) from None
    images_dir = Path(images_dir) if images_dir is not None else model_dir
    frames = []
    for image_id in sorted(rec.images):
        im = rec.images[image_id]
        if not im.has_pose:
            continue
        cam = rec.cameras[im.camera_id]
        try:
            K, dist = _camera_params(cam)
        except TesseraError as e:
            raise TesseraError(str(e), model_dir) from None
        T = np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]])
        frames.append(Frame((images_dir / im.name).resolve(), Camera(cam.width, cam.height, K, T, dist)))
    pts = [rec.points3D[i] for i in sorted(rec.points3D)]
    points = np.array([p.xyz for p in pts], dtype=np.float64).reshape(-1, 3)
    colors = np.array([p.color for p in pts], dtype=np.uint8).reshape(-1, 3)
    return SparseModel(frames, points, colors)


def _colmap_camera(c: Camera, camera_id: int):
    import pycolmap

    from .colmap_text import camera_model

    model, params = camera_model(c)
    return pycolmap.Camera(model=model, width=c.width, height=c.height, params=params,
                           camera_id=camera_id)


def build_reconstruction(model: SparseModel, images_dir: Path):
    """A ``pycolmap.Reconstruction`` holding ``model``; image names relative to ``images_dir``."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    camera_ids: dict[tuple, int] = {}
    for image_id, f in enumerate(model.frames, start=1):
        c = f.camera
        key = (c.width, c.height, *c.K.ravel(), *c.dist)
        if key not in camera_ids:
            camera_ids[key] = len(camera_ids) + 1
            rec.add_camera_with_trivial_rig(_colmap_camera(c, camera_ids[key]))
        name = os.path.relpath(f.image_path, images_dir).replace(os.sep, "/")
        im = pycolmap.Image(name=name, camera_id=camera_ids[key], image_id=image_id)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(c.cam_from_world[:3, :4]))
    for xyz, rgb in zip(model.points, model.colors):
        rec.add_point3D(np.asarray(xyz, np.float64), pycolmap.Track(), np.asarray(rgb, np.uint8))
    return rec


def write_colmap(model_dir: str | os.PathLike, model: SparseModel, images_dir: str | os.PathLike,
                 text: bool = False) -> None:
    """Write ``model`` as a COLMAP model folder (binary, or text), replacing it atomically.
    Text needs numpy only (``colmap_text``); binary goes through pycolmap."""
    if text:
        from .colmap_text import write_colmap_text

        write_colmap_text(model_dir, model.frames, model.points, model.colors, images_dir)
        return
    rec = build_reconstruction(model, Path(images_dir).resolve())
    with atomic_dir(model_dir) as tmp:
        rec.write_binary(str(tmp))
