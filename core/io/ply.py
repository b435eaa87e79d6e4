"""3D Gaussian splatting PLY, exactly as the reference implementation (graphdeco) writes it.

One ``vertex`` element with float properties, in this order:
``x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 f_rest_0 … f_rest_{3(K-1)-1} opacity
scale_0 scale_1 scale_2 rot_0 rot_1 rot_2 rot_3``.
``f_rest`` is channel-major: ``f_rest_{c·(K-1) + j}`` is coefficient ``j + 1`` of colour
channel ``c``. Scales are logs, opacity a logit, rotation a wxyz quaternion. The SH
degree follows from the number of ``f_rest`` properties (0, 9, 24 or 45).

numpy only: the add-on imports this inside Blender.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import TesseraError
from ..gaussians import Gaussians, sh_degree_from_count
from .atomic import atomic_write

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_MAX_HEADER = 1 << 16


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list[tuple[str, str]]  # (name, numpy type code); list properties rejected


@dataclass
class PlyHeader:
    format: str  # "ascii", "binary_little_endian" or "binary_big_endian"
    elements: list[PlyElement]
    data_offset: int  # byte offset of the body


def property_names(sh_degree: int) -> list[str]:
    """The reference implementation's vertex property names for ``sh_degree``."""
    n_rest = 3 * ((sh_degree + 1) ** 2 - 1)
    return (
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        + [f"f_rest_{i}" for i in range(n_rest)]
        + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    )


def read_header(data: bytes, path) -> PlyHeader:
    """Parse a PLY header from the start of ``data``."""
    if not data.startswith(b"ply"):
        raise TesseraError("not a PLY file (no 'ply' magic)", path)
    end = data.find(b"end_header", 0, _MAX_HEADER)
    if end < 0:
        raise TesseraError("PLY header has no 'end_header'", path)
    offset = data.index(b"\n", end) + 1
    lines = data[:end].decode("ascii", errors="replace").splitlines()[1:]
    fmt, elements = None, []
    for line in lines:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            elements.append(PlyElement(words[1], _parse_count(words[2], path), []))
        elif words[0] == "property" and elements:
            elements[-1].properties.append(_parse_property(words, elements[-1].name, path))
        else:
            raise TesseraError(f"malformed PLY header line {line!r}", path)
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise TesseraError(f"unsupported PLY format {fmt!r}", path)
    return PlyHeader(fmt, elements, offset)


def _parse_count(word: str, path) -> int:
    if not word.isdigit():
        raise TesseraError(f"PLY element count {word!r} is not a number", path)
    return int(word)


def _parse_property(words: list[str], element: str, path) -> tuple[str, str]:
    if words[1] == "list":
        raise TesseraError(f"PLY element {element!r} has list properties; not a 3DGS PLY", path)
    if len(words) != 3 or words[1] not in _TYPES:
        raise TesseraError(f"malformed PLY property {' '.join(words)!r}", path)
    return words[2], _TYPES[words[1]]


def read_vertices(path: str | os.PathLike) -> np.ndarray:
    """The ``vertex`` element of a PLY file as a structured array (any property set)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise TesseraError(f"cannot read: {e.strerror}", path) from None
    header = read_header(data, path)
    if not header.elements or header.elements[0].name != "vertex":
        raise TesseraError("PLY has no leading 'vertex' element", path)
    el = header.elements[0]
    if header.format == "ascii":
        return _read_ascii(data[header.data_offset:], el, path)
    order = "<" if header.format == "binary_little_endian" else ">"
    dtype = np.dtype([(name, order + code) for name, code in el.properties])
    need = el.count * dtype.itemsize
    body = data[header.data_offset:header.data_offset + need]
    if len(body) < need:
        raise TesseraError(
            f"truncated PLY: {el.count} vertices need {need} bytes, file has {len(body)}", path)
    return np.frombuffer(body, dtype=dtype, count=el.count)


def _read_ascii(body: bytes, el: PlyElement, path) -> np.ndarray:
    dtype = np.dtype([(name, code) for name, code in el.properties])
    lines = body.decode("ascii", errors="replace").splitlines()[: el.count]
    if len(lines) < el.count:
        raise TesseraError(f"truncated PLY: {el.count} vertices declared, {len(lines)} found", path)
    try:
        table = np.array([line.split() for line in lines], dtype=np.float64)
    except ValueError:
        raise TesseraError("malformed ASCII PLY body (ragged or non-numeric rows)", path) from None
    if table.shape != (el.count, len(el.properties)):
        raise TesseraError(
            f"malformed ASCII PLY body: rows of {table.shape[-1]} values, expected {len(el.properties)}", path)
    out = np.empty(el.count, dtype=dtype)
    for i, (name, _) in enumerate(el.properties):
        out[name] = table[:, i]
    return out


def read_ply(path: str | os.PathLike) -> Gaussians:
    """Read a 3DGS PLY (binary or ASCII, SH degree 0–3) into ``Gaussians``."""
    v = read_vertices(path)
    names = set(v.dtype.names)
    n_rest = sum(1 for n in names if n.startswith("f_rest_"))
    k = n_rest // 3 + 1
    if n_rest % 3 or sh_degree_from_count(k) is None:
        raise TesseraError(
            f"{n_rest} f_rest properties match no SH degree 0-3 (expected 0, 9, 24 or 45)", path)
    missing = [n for n in property_names(sh_degree_from_count(k)) if n not in names and n[0] != "n"]
    if missing:
        raise TesseraError(f"not a 3DGS PLY: missing properties {', '.join(missing[:6])}", path)

    def cols(*keys):
        if not keys:
            return np.zeros((len(v), 0), dtype=np.float32)
        return np.stack([v[key].astype(np.float32) for key in keys], axis=-1)

    rest = cols(*[f"f_rest_{i}" for i in range(n_rest)]).reshape(len(v), 3, k - 1)
    sh = np.concatenate([cols("f_dc_0", "f_dc_1", "f_dc_2")[:, None], rest.transpose(0, 2, 1)], 1)
    g = Gaussians(
        means=cols("x", "y", "z"),
        quats=cols("rot_0", "rot_1", "rot_2", "rot_3"),
        log_scales=cols("scale_0", "scale_1", "scale_2"),
        opacity_logits=v["opacity"].astype(np.float32),
        sh=np.ascontiguousarray(sh),
    )
    check_finite(g, path)
    return g


def check_finite(g: Gaussians, path=None) -> None:
    """Raise ``TesseraError`` naming the first field with NaN or infinite values."""
    for name in ("means", "quats", "log_scales", "opacity_logits", "sh"):
        bad = ~np.isfinite(getattr(g, name))
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise TesseraError(f"non-finite {name} ({int(bad.sum())} values, first at splat {row})", path)


def gaussians_to_table(g: Gaussians) -> np.ndarray:
    """Structured float32 array with the reference property names and channel-major f_rest."""
    names = property_names(g.sh_degree)
    n = len(g)
    rest = g.sh[:, 1:].transpose(0, 2, 1).reshape(n, 3 * (g.sh.shape[1] - 1))  # [N, 3·(K-1)], channel-major
    columns = np.concatenate(
        [g.means, np.zeros((n, 3)), g.sh[:, 0], rest, g.opacity_logits[:, None], g.log_scales, g.quats],
        axis=1,
    ).astype(np.float32)
    assert columns.shape[1] == len(names)
    table = np.empty(n, dtype=[(name, "<f4") for name in names])
    for i, name in enumerate(names):
        table[name] = columns[:, i]
    return table


def write_ply(path: str | os.PathLike, g: Gaussians, ascii: bool = False) -> None:
    """Write ``g`` as a 3DGS PLY (binary little-endian by default), atomically."""
    check_finite(g, path)
    table = gaussians_to_table(g)
    fmt = "ascii" if ascii else "binary_little_endian"
    header = "\n".join(
        ["ply", f"format {fmt} 1.0", f"element vertex {len(g)}"]
        + [f"property float {name}" for name in table.dtype.names]
        + ["end_header", ""]
    )
    with atomic_write(path) as f:
        f.write(header.encode("ascii"))
        if ascii:
            rows = table.view(np.float32).reshape(len(g), -1) if len(g) else np.zeros((0, 0))
            np.savetxt(f, rows, fmt="%.9g")
        else:
            f.write(table.tobytes())
