"""Niantic's ``.spz`` (versions 2 and 3): a gzip stream of a 16-byte header and quantised,
attribute-major arrays.

Header, little-endian: ``u32 magic 0x5053474E ("NGSP")``, ``u32 version``, ``u32 N``,
``u8 sh_degree``, ``u8 fractional_bits``, ``u8 flags`` (0x1 antialiased, 0x2 extensions
follow the data), ``u8 reserved``. Then, for all N splats one attribute after the other:

============  =========  ===========================================================
positions     3 × 3 B    signed 24-bit fixed point, value · 2^fractional_bits
alphas        1 B        round(sigmoid(logit) · 255)
colours       3 B        round(DC · 0.15 · 255 + 127.5)
scales        3 B        round((log-scale + 10) · 16)
rotations     3 B (v2)   x, y, z of the unit quaternion with w ≥ 0, as q · 127.5 + 127.5
              4 B (v3)   "smallest three": bits 31–30 index of the largest |component|
                         (x, y, z, w order); then the other three in that order, 10 bits
                         each: sign (relative to the largest) and 9-bit |q| · 511 / √½
SH            K·3 B      bands 1–3, coefficient-major with RGB inside, round(c·128) + 128
                         quantised to 5 bits for band 1 and 4 bits above (the writer)
============  =========  ===========================================================

Frames: by the format's definition the file is RUB (x right, y up, z back, as glTF);
Tessera's world is Blender's (Z up). Reading and writing rotate between the two as glTF
does (``world_from_rub``: x → x, y → z, z → −y), means, rotations and SH together.

Quantisation (what a PLY → .spz → PLY round trip keeps): positions 2^−fb (fb = 12 unless
the extent needs fewer bits), opacity 1/510, DC 1/(2·0.15·255) ≈ 0.013, log-scales 1/32,
rotations ≈ 0.0007 per component (v3), SH (in the file frame) band 1 4.5/128, higher bands
8.5/128 (half a bucket and the rounding).

Version 4 (zstd streams) and SH degree 4 are refused with a message; numpy only (the
add-on imports this inside Blender).
"""

from __future__ import annotations

import gzip
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import TesseraError
from ..gaussians import Gaussians
from .atomic import atomic_write
from .ply import check_finite

MAGIC = 0x5053474E
HEADER = struct.Struct("<IIIBBBB")
COLOR_SCALE = 0.15
SQRT1_2 = np.float32(0.7071067811865476)
FLAG_ANTIALIASED, FLAG_EXTENSIONS = 0x1, 0x2
SH_BITS = (5, 4)  # band 1, bands 2–3 (Niantic's defaults)

# Tessera's world (Blender, Z up) from the file's RUB frame (Y up), as glTF maps them.
WORLD_FROM_RUB = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


@dataclass(frozen=True)
class SpzHeader:
    version: int
    count: int
    sh_degree: int
    fractional_bits: int
    flags: int

    @property
    def antialiased(self) -> bool:
        return bool(self.flags & FLAG_ANTIALIASED)


def _sh_dim(degree: int) -> int:
    return (degree + 1) ** 2 - 1


def _payload_size(h: SpzHeader) -> int:
    rot = 3 if h.version == 2 else 4
    return h.count * (9 + 1 + 3 + 3 + rot + 3 * _sh_dim(h.sh_degree))


# ---------------------------------------------------------------- encoding (Tessera → file)

def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.round(x), 0, 255).astype(np.uint8)


def _fractional_bits(means: np.ndarray, path) -> int:
    """12 bits (Niantic's default) unless the extent needs fewer; the 24-bit range is ±2^(23−fb)."""
    reach = float(np.abs(means).max()) if len(means) else 0.0
    for fb in range(12, 3, -1):
        if reach < 2.0 ** (23 - fb) - 1:
            return fb
    raise TesseraError(f"positions reach {reach:.6g}: beyond the .spz range (±{2 ** 19}) even at 4 fractional "
                       "bits", path)


def _pack_positions(means: np.ndarray, fb: int) -> np.ndarray:
    fixed = np.round(means.astype(np.float64) * (1 << fb)).astype(np.int64) & 0xFFFFFF  # two's complement
    out = np.empty(means.shape + (3,), np.uint8)
    for b in range(3):
        out[..., b] = (fixed >> (8 * b)) & 0xFF
    return out.reshape(-1)


def _pack_quats_v3(q_wxyz: np.ndarray) -> np.ndarray:
    q = q_wxyz[:, [1, 2, 3, 0]].astype(np.float64)  # xyzw, the file's order
    q /= np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-30)
    n = len(q)
    big = np.argmax(np.abs(q), axis=1)
    neg_big = q[np.arange(n), big] < 0
    comp = big.astype(np.uint32)
    for i in range(4):
        keep = big != i
        mag = np.floor(511 * np.abs(q[:, i]) / SQRT1_2 + 0.5).astype(np.uint32).clip(0, 511)
        neg = ((q[:, i] < 0) ^ neg_big).astype(np.uint32)
        comp = np.where(keep, (comp << 10) | (neg << 9) | mag, comp)
    return comp.astype("<u4").view(np.uint8)


def _quantise_sh(sh: np.ndarray, bits: int) -> np.ndarray:
    q = np.clip(np.round(sh.astype(np.float64) * 128) + 128, 0, 255).astype(np.int64)
    bucket = 1 << (8 - bits)
    return np.clip((q + bucket // 2) // bucket * bucket, 0, 255).astype(np.uint8)


def encode_spz(g: Gaussians, path=None) -> bytes:
    """The uncompressed version-3 payload (header + arrays) of ``g`` (Tessera's world)."""
    check_finite(g, path)
    f = g.transformed(np.linalg.inv(WORLD_FROM_RUB))  # into the file's RUB frame
    fb = _fractional_bits(f.means, path)
    deg = f.sh_degree
    rest = f.sh[:, 1:]  # [N, K-1, 3]
    sh = np.concatenate([_quantise_sh(rest[:, :3], SH_BITS[0]), _quantise_sh(rest[:, 3:], SH_BITS[1])], axis=1)
    parts = [HEADER.pack(MAGIC, 3, len(f), deg, fb, 0, 0), _pack_positions(f.means, fb),
             _u8(f.opacities * 255), _u8(f.sh[:, 0] * (COLOR_SCALE * 255) + 127.5).reshape(-1),
             _u8((f.log_scales + 10) * 16).reshape(-1), _pack_quats_v3(f.quats), sh.reshape(-1)]
    return b"".join(np.ascontiguousarray(p).tobytes() if isinstance(p, np.ndarray) else p for p in parts)


def write_spz(path: str | os.PathLike, g: Gaussians) -> None:
    """Write ``g`` as a version-3 .spz file, atomically."""
    payload = encode_spz(g, path)
    with atomic_write(path) as fh:
        fh.write(gzip.compress(payload, compresslevel=6, mtime=0))


# ---------------------------------------------------------------- decoding (file → Tessera)

def _unpack_positions(raw: np.ndarray, fb: int) -> np.ndarray:
    b = raw.reshape(-1, 3, 3).astype(np.int32)
    v = b[..., 0] | (b[..., 1] << 8) | (b[..., 2] << 16)
    v = np.where(v & 0x800000, v - (1 << 24), v)  # sign-extend bit 23
    return (v / float(1 << fb)).astype(np.float32)


def _unpack_quats(raw: np.ndarray, version: int) -> np.ndarray:
    """wxyz ``[N, 4]`` from v2's 3 bytes or v3's 4 bytes a splat."""
    if version == 2:
        xyz = raw.reshape(-1, 3).astype(np.float32) / 127.5 - 1
        w = np.sqrt(np.maximum(0, 1 - (xyz * xyz).sum(1)))
        return np.concatenate([w[:, None], xyz], axis=1)
    comp = raw.reshape(-1, 4).copy().view("<u4")[:, 0].astype(np.uint32)
    n = len(comp)
    big = (comp >> 30).astype(np.int64)
    q = np.zeros((n, 4), np.float32)  # xyzw
    for i in range(3, -1, -1):  # the last-packed component sits in the lowest bits
        here = big != i
        mag = (comp & 0x1FF).astype(np.float32) * (SQRT1_2 / 511)
        neg = (comp >> 9) & 1
        q[here, i] = np.where(neg[here] == 1, -mag[here], mag[here])
        comp = np.where(here, comp >> 10, comp)
    rest = (q * q).sum(1)
    q[np.arange(n), big] = np.sqrt(np.maximum(0, 1 - rest))
    return q[:, [3, 0, 1, 2]]


def _gunzip(data: bytes, path: Path) -> bytes:
    if data[:4] == struct.pack("<I", MAGIC):
        raise TesseraError("is an .spz version 4 file (zstd streams), which Tessera cannot read yet: "
                           "re-save it as version 3", path)
    if data[:2] != b"\x1f\x8b":
        raise TesseraError("not an .spz file (no gzip stream)", path)
    try:
        return gzip.decompress(data)
    except (EOFError, OSError, zlib.error) as e:
        raise TesseraError(f"truncated or corrupt .spz (gzip: {e})", path) from None


def read_spz_header(payload: bytes, path: Path) -> SpzHeader:
    if len(payload) < HEADER.size:
        raise TesseraError(f"truncated .spz: {len(payload)} bytes, shorter than its header", path)
    magic, version, count, deg, fb, flags, _ = HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise TesseraError(f"wrong magic 0x{magic:08x} (expected 0x{MAGIC:08x}): not an .spz file", path)
    if version not in (2, 3):
        raise TesseraError(f".spz version {version} is not supported (versions 2 and 3 are)", path)
    if deg > 3:
        raise TesseraError(f"SH degree {deg}: Tessera supports degrees 0–3", path)
    if not 1 <= fb <= 23:
        raise TesseraError(f"{fb} fractional bits: not a valid .spz header", path)
    h = SpzHeader(version, count, deg, fb, flags)
    need, have = HEADER.size + _payload_size(h), len(payload)
    if have < need or (have > need and not flags & FLAG_EXTENSIONS):
        raise TesseraError(f"truncated or corrupt .spz: {count} splats need {need} bytes, the stream has {have}",
                           path)
    return h


def decode_spz(payload: bytes, path=None) -> tuple[Gaussians, SpzHeader]:
    """``(Gaussians in Tessera's world, header)`` of an uncompressed payload."""
    path = Path(path) if path is not None else None
    h = read_spz_header(payload, path)
    n, k = h.count, _sh_dim(h.sh_degree)
    sizes = [9 * n, n, 3 * n, 3 * n, (3 if h.version == 2 else 4) * n, 3 * k * n]
    arrays, at = [], HEADER.size
    for s in sizes:
        arrays.append(np.frombuffer(payload, np.uint8, s, at))
        at += s
    pos, alpha, col, scl, rot, sh_raw = arrays
    a = np.clip(alpha.astype(np.float64) / 255, 0.5 / 255, 1 - 0.5 / 255)  # 0 and 255 stay finite
    dc = ((col.reshape(n, 1, 3).astype(np.float32) / 255) - 0.5) / COLOR_SCALE
    rest = (sh_raw.reshape(n, k, 3).astype(np.float32) - 128) / 128
    g = Gaussians(means=_unpack_positions(pos, h.fractional_bits), quats=_unpack_quats(rot, h.version),
                  log_scales=(scl.reshape(n, 3).astype(np.float32) / 16 - 10),
                  opacity_logits=np.log(a / (1 - a)).astype(np.float32),
                  sh=np.concatenate([dc, rest], axis=1).astype(np.float32))
    return g.transformed(WORLD_FROM_RUB), h


def read_spz(path: str | os.PathLike, with_header: bool = False):
    """Read an .spz file into ``Gaussians`` (Tessera's world); raises ``TesseraError``."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise TesseraError(f"cannot read: {e.strerror}", path) from None
    g, h = decode_spz(_gunzip(data, path), path)
    return (g, h) if with_header else g
