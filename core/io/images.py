"""Image sizes from file headers (PNG, JPEG, EXR) without decoding, numpy-free.

The add-on needs image sizes inside Blender, where no image library of ours is loaded.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from ..errors import TesseraError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr")


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` of a PNG, JPEG or OpenEXR file, read from its header."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError as e:
        raise TesseraError(f"cannot read image: {e.strerror}", path) from None
    if head.startswith(b"\x89PNG\r\n\x1a\n") and len(head) >= 24:
        return struct.unpack(">II", head[16:24])
    if head.startswith(b"\xff\xd8"):
        return _jpeg_size(path)
    if head.startswith(b"\x76\x2f\x31\x01"):
        return _exr_size(head, path)
    raise TesseraError("not a PNG, JPEG or OpenEXR image (or truncated)", path)


def _jpeg_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            raise TesseraError("corrupt JPEG (bad marker)", path)
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2:i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        i += 2 + length
    raise TesseraError("corrupt JPEG (no frame header)", path)


def _exr_size(head: bytes, path: Path) -> tuple[int, int]:
    i = 8
    while i < len(head) and head[i] != 0:
        name_end = head.index(b"\0", i)
        type_end = head.index(b"\0", name_end + 1)
        (size,) = struct.unpack("<i", head[type_end + 1:type_end + 5])
        value = head[type_end + 5:type_end + 5 + size]
        if head[i:name_end] == b"dataWindow":
            xmin, ymin, xmax, ymax = struct.unpack("<4i", value)
            return xmax - xmin + 1, ymax - ymin + 1
        i = type_end + 5 + size
    raise TesseraError("OpenEXR header has no dataWindow", path)


def find_image(base: Path) -> Path | None:
    """``base`` itself if it exists, else ``base`` with the first image suffix that exists."""
    if base.is_file():
        return base
    for suffix in IMAGE_SUFFIXES:
        p = base.with_name(base.name + suffix)
        if p.is_file():
            return p
    return None
