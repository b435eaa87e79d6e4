"""COLMAP ``cameras`` and ``images`` (binary or text) read with numpy alone: the add-on's
Import Cameras reads a COLMAP model inside Blender, where pycolmap is not loaded.

Binary layouts (little-endian; COLMAP's ``model.cc``):
- cameras.bin: uint64 count; per camera int32 id, int32 model, uint64 width, uint64 height,
  float64 × (the model's parameter count).
- images.bin: uint64 count; per image int32 id, float64 × 4 quaternion wxyz (cam_from_world),
  float64 × 3 translation, int32 camera id, the name (NUL-terminated), uint64 point count,
  then per point float64 x, y and int64 point id.
Text: the same fields, one camera a line; two lines an image (the second its 2D points).
The pinhole-family models only (as ``colmap.read_colmap``); frames come in image-id order.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import TesseraError
from ..gaussians import rotation_from_quat
from .colmap import _CAMERA_PARAMS, pinhole, suspect_file
from .transforms import Frame

MODEL_NAMES = {0: "SIMPLE_PINHOLE", 1: "PINHOLE", 2: "SIMPLE_RADIAL", 3: "RADIAL", 4: "OPENCV",
               5: "OPENCV_FISHEYE", 6: "FULL_OPENCV", 7: "FOV", 8: "SIMPLE_RADIAL_FISHEYE",
               9: "RADIAL_FISHEYE", 10: "THIN_PRISM_FISHEYE"}


def _cameras_bin(path: Path) -> dict[int, tuple]:
    data = path.read_bytes()
    (n,), at, out = struct.unpack_from("<Q", data), 8, {}
    for _ in range(n):
        cid, model, w, h = struct.unpack_from("<iiQQ", data, at)
        k = _CAMERA_PARAMS[model]
        out[cid] = (MODEL_NAMES[model], int(w), int(h), np.frombuffer(data, "<f8", k, at + 24).copy())
        at += 24 + 8 * k
    return out


def _cameras_txt(path: Path) -> dict[int, tuple]:
    out = {}
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            f = line.split()
            out[int(f[0])] = (f[1], int(f[2]), int(f[3]), np.array([float(v) for v in f[4:]]))
    return out


def _images_bin(path: Path) -> list[tuple]:
    data = path.read_bytes()
    (n,), at, out = struct.unpack_from("<Q", data), 8, []
    for _ in range(n):
        iid, *qt, cid = struct.unpack_from("<i7di", data, at)
        end = data.index(b"\0", at + 64)
        name = data[at + 64:end].decode()
        (npts,) = struct.unpack_from("<Q", data, end + 1)
        out.append((iid, np.array(qt[:4]), np.array(qt[4:]), cid, name))
        at = end + 1 + 8 + 24 * npts
    return out


def _images_txt(path: Path) -> list[tuple]:
    rows = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
    out = []
    for line in rows[::2]:
        if line.strip():
            f = line.split(maxsplit=9)
            out.append((int(f[0]), np.array([float(v) for v in f[1:5]]), np.array([float(v) for v in f[5:8]]),
                        int(f[8]), f[9].strip()))
    return out


def _pick(model_dir: Path, stem: str) -> tuple[Path, bool]:
    for suffix, binary in ((".bin", True), (".txt", False)):
        if (model_dir / f"{stem}{suffix}").is_file():
            return model_dir / f"{stem}{suffix}", binary
    raise TesseraError(f"not a COLMAP model (no {stem}.bin or {stem}.txt)", model_dir)


def read_colmap_frames(model_dir: str | os.PathLike, images_dir: str | os.PathLike | None = None) -> list[Frame]:
    """The registered images of a COLMAP model as frames (``images_dir/name``), image-id order."""
    model_dir = Path(model_dir)
    cam_path, cam_bin = _pick(model_dir, "cameras")
    img_path, img_bin = _pick(model_dir, "images")
    bad = suspect_file(model_dir)
    if bad is not None:
        raise TesseraError("cannot read COLMAP model: the file is truncated or corrupt", bad)
    try:
        cams = (_cameras_bin if cam_bin else _cameras_txt)(cam_path)
    except (ValueError, IndexError, KeyError, struct.error, UnicodeDecodeError) as e:
        raise TesseraError(f"cannot read COLMAP cameras: {e}", cam_path) from None
    try:
        images = (_images_bin if img_bin else _images_txt)(img_path)
    except (ValueError, IndexError, struct.error, UnicodeDecodeError) as e:
        raise TesseraError(f"cannot read COLMAP images: {e}", img_path) from None
    images_dir = Path(images_dir) if images_dir is not None else model_dir
    frames = []
    for iid, q, t, cid, name in sorted(images, key=lambda r: r[0]):
        if cid not in cams:
            raise TesseraError(f"image {iid} ({name}) names camera {cid}, which the model lacks", img_path)
        model, w, h, params = cams[cid]
        K, dist = pinhole(model, params, f"camera {cid}", cam_path)
        if not (np.isfinite(q).all() and np.isfinite(t).all() and np.linalg.norm(q) > 0):
            raise TesseraError(f"image {iid} ({name}): non-finite or zero pose", img_path)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = rotation_from_quat(q), t
        frames.append(Frame((images_dir / name).resolve(), Camera(w, h, K, T, dist)))
    if not frames:
        raise TesseraError("the COLMAP model has no images", img_path)
    return frames
