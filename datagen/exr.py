"""A small OpenEXR reader and writer in numpy: scanline images, NONE/ZIPS/ZIP compression.

Render workers run inside Blender, whose own OpenEXR libraries clash with those of the
OpenEXR Python package (opening a file crashes the process), so datagen reads Blender's
multilayer pass files and writes depth maps with this module; tests check it against
the OpenEXR package. Single- and multi-part files; HALF, FLOAT and UINT channels.
Images are ``[H, W]`` arrays per channel, row 0 at the top.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

MAGIC = b"\x76\x2f\x31\x01"
NONE, ZIPS, ZIP = 0, 2, 3
_LINES = {NONE: 1, ZIPS: 1, ZIP: 16}
_DTYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}
_MULTIPART, _TILED = 0x1000, 0x200


def _attributes(data: bytes, pos: int) -> tuple[dict[str, tuple[str, bytes]], int]:
    """One header: name -> (type, raw value); returns it and the position after its terminator."""
    attrs = {}
    while data[pos] != 0:
        name_end = data.index(b"\0", pos)
        type_end = data.index(b"\0", name_end + 1)
        (size,) = struct.unpack_from("<i", data, type_end + 1)
        start = type_end + 5
        attrs[data[pos:name_end].decode()] = (data[name_end + 1:type_end].decode(), data[start:start + size])
        pos = start + size
    return attrs, pos + 1


def _channels(raw: bytes) -> list[tuple[str, int]]:
    """(name, pixel type) of a chlist, in file (alphabetical) order."""
    out, pos = [], 0
    while raw[pos] != 0:
        end = raw.index(b"\0", pos)
        pixel_type, _, xs, ys = struct.unpack_from("<iB3xii", raw, end + 1)
        if (xs, ys) != (1, 1):
            raise ValueError("subsampled EXR channels are not supported")
        out.append((raw[pos:end].decode(), pixel_type))
        pos = end + 17
    return out


def _unpredict(buf: bytes, size: int) -> bytes:
    """Undo OpenEXR's ZIP byte predictor and interleaving."""
    d = np.frombuffer(zlib.decompress(buf), dtype=np.uint8).astype(np.int64)
    if len(d) != size:
        raise ValueError("corrupt ZIP block in EXR")
    d[1:] -= 128
    t = (np.cumsum(d) & 0xFF).astype(np.uint8)
    out = np.empty(size, dtype=np.uint8)
    half = (size + 1) // 2
    out[0::2], out[1::2] = t[:half], t[half:]
    return out.tobytes()


def _predict(raw: bytes) -> bytes:
    """OpenEXR's ZIP byte interleaving and predictor, then deflate."""
    b = np.frombuffer(raw, dtype=np.uint8)
    t = np.concatenate([b[0::2], b[1::2]]).astype(np.int64)
    d = t.copy()
    d[1:] = (t[1:] - t[:-1] + 128) & 0xFF
    return zlib.compress(d.astype(np.uint8).tobytes(), 6)


def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """All channels of a scanline EXR (every part of a multi-part one): name -> ``[H, W]``."""
    data = Path(path).read_bytes()
    if data[:4] != MAGIC:
        raise ValueError(f"{path}: not an OpenEXR file")
    (version,) = struct.unpack_from("<i", data, 4)
    if version & _TILED:
        raise ValueError(f"{path}: tiled EXR files are not supported")
    multipart, pos, headers = bool(version & _MULTIPART), 8, []
    while True:
        attrs, pos = _attributes(data, pos)
        headers.append(attrs)
        if not multipart or data[pos] == 0:
            pos += 1 if multipart else 0
            break
    parts = [_part_layout(h) for h in headers]
    images: list[dict[str, np.ndarray]] = [{} for _ in parts]
    for p, layout in enumerate(parts):
        offsets = np.frombuffer(data, dtype="<u8", count=layout["chunks"], offset=pos)
        pos += 8 * layout["chunks"]
        images[p] = _read_part(data, offsets, layout, multipart)
    return {k: v for im in images for k, v in im.items()}


def _part_layout(h: dict) -> dict:
    compression = h["compression"][1][0]
    if compression not in _LINES:
        raise ValueError(f"EXR compression {compression} is not supported (NONE, ZIPS, ZIP only)")
    x0, y0, x1, y1 = struct.unpack("<4i", h["dataWindow"][1])
    width, height = x1 - x0 + 1, y1 - y0 + 1
    lines = _LINES[compression]
    return {"channels": _channels(h["channels"][1]), "compression": compression, "width": width,
            "height": height, "y0": y0, "lines": lines, "chunks": -(-height // lines)}


def _read_part(data: bytes, offsets: np.ndarray, layout: dict, multipart: bool) -> dict[str, np.ndarray]:
    w, h, chans = layout["width"], layout["height"], layout["channels"]
    out = {name: np.zeros((h, w), dtype=_DTYPES[t]) for name, t in chans}
    row_bytes = sum(_DTYPES[t].itemsize for _, t in chans) * w
    for off in offsets:
        pos = int(off) + (4 if multipart else 0)
        y, size = struct.unpack_from("<ii", data, pos)
        row = y - layout["y0"]
        n = min(layout["lines"], h - row)
        buf = data[pos + 8:pos + 8 + size]
        if size < n * row_bytes:
            buf = _unpredict(buf, n * row_bytes)
        at = 0
        for r in range(row, row + n):
            for name, t in chans:
                k = _DTYPES[t].itemsize * w
                out[name][r] = np.frombuffer(buf, dtype=_DTYPES[t], count=w, offset=at)
                at += k
    return out


def _attr(name: str, typ: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + typ.encode() + b"\0" + struct.pack("<i", len(value)) + value


def write_exr(path: str | Path, channels: dict[str, np.ndarray], compression: int = ZIP) -> None:
    """Write ``channels`` (name -> ``[H, W]``, stored as 32-bit float) as a single-part scanline EXR."""
    names = sorted(channels)
    arrays = [np.ascontiguousarray(channels[n], dtype="<f4") for n in names]
    h, w = arrays[0].shape
    if any(a.shape != (h, w) for a in arrays):
        raise ValueError(f"{[a.shape for a in arrays]=}, expected equal (H, W)")
    chlist = b"".join(n.encode() + b"\0" + struct.pack("<iB3xii", 2, 0, 1, 1) for n in names) + b"\0"
    box = struct.pack("<4i", 0, 0, w - 1, h - 1)
    header = (MAGIC + struct.pack("<i", 2) + _attr("channels", "chlist", chlist)
              + _attr("compression", "compression", bytes([compression])) + _attr("dataWindow", "box2i", box)
              + _attr("displayWindow", "box2i", box) + _attr("lineOrder", "lineOrder", b"\0")
              + _attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
              + _attr("screenWindowCenter", "v2f", struct.pack("<2f", 0, 0))
              + _attr("screenWindowWidth", "float", struct.pack("<f", 1.0)) + b"\0")
    lines = _LINES[compression]
    chunks = []
    for y in range(0, h, lines):
        raw = b"".join(a[r].tobytes() for r in range(y, min(y + lines, h)) for a in arrays)
        if compression != NONE:
            packed = _predict(raw)
            raw = packed if len(packed) < len(raw) else raw
        chunks.append(struct.pack("<ii", y, len(raw)) + raw)
    pos = len(header) + 8 * len(chunks)
    offsets = []
    for c in chunks:
        offsets.append(pos)
        pos += len(c)
    Path(path).write_bytes(header + np.array(offsets, dtype="<u8").tobytes() + b"".join(chunks))
