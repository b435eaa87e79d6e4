""".spz: round trip within the format's quantisation; files written byte by byte from the
format description (an independent writer) read back to the values put in; bad files
give one line naming them."""

import gzip
import math
import struct
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import TesseraError
from core.gaussians import Gaussians, sh_basis
from core.io.spz import WORLD_FROM_RUB, read_spz, write_spz

# Tessera's world from the file's RUB frame, written out: x → x, y (up) → z, z (back) → −y.
M = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float64)


def test_frame_is_gltf_y_up_to_blender_z_up():
    np.testing.assert_array_equal(WORLD_FROM_RUB[:3, :3], M)


def _in_file_frame(g: Gaussians) -> Gaussians:
    return g.transformed(np.linalg.inv(WORLD_FROM_RUB))


def test_roundtrip_within_quantisation(tmp_path):
    g = Gaussians.random(3000, sh_degree=3, seed=4, extent=3.0)
    g.sh[:, 1:] *= 0.3  # SH rest coefficients in the format's range [-1, 1)
    write_spz(tmp_path / "g.spz", g)
    back = read_spz(tmp_path / "g.spz")
    assert len(back) == len(g) and back.sh_degree == 3
    assert (tmp_path / "g.spz").stat().st_size < 3000 * 65  # compressed below the raw 65 B a splat
    np.testing.assert_allclose(back.means, g.means, atol=0.5 / 4096 + 1e-6)  # 12 fractional bits
    np.testing.assert_allclose(back.opacities, g.opacities, atol=0.5 / 255 + 1e-6)
    np.testing.assert_allclose(back.log_scales, g.log_scales, atol=0.5 / 16 + 1e-5)
    q = g.quats / np.linalg.norm(g.quats, axis=1, keepdims=True)
    dot = np.abs((back.quats * q).sum(1))
    assert dot.min() > 1 - 1e-5  # smallest three: |Δq| ≈ 0.0007 per component
    np.testing.assert_allclose(back.sh[:, 0], g.sh[:, 0], atol=0.5 / (0.15 * 255) + 1e-5)
    a, b = _in_file_frame(g).sh, _in_file_frame(back).sh  # quantised in the file's frame
    a = np.clip(a, -1, 127 / 128)
    assert np.abs(a[:, 1:4] - b[:, 1:4]).max() <= 4.5 / 128 + 1e-5  # band 1: 5 bits
    assert np.abs(a[:, 4:] - b[:, 4:]).max() <= 8.5 / 128 + 1e-5  # bands 2–3: 4 bits


def test_large_scene_uses_fewer_fractional_bits(tmp_path):
    g = Gaussians.random(50, seed=1, extent=3000.0)  # beyond 12 bits' ±2048
    write_spz(tmp_path / "big.spz", g)
    fb = gzip.decompress((tmp_path / "big.spz").read_bytes())[13]
    assert fb == 11  # |x| < 3000 < 2^(23 − 11)
    np.testing.assert_allclose(read_spz(tmp_path / "big.spz").means, g.means, atol=0.5 / 2048 + 1e-3)


# --- an independent writer: one splat at a time, from the format description -------------

def _fixed24(v: float, fb: int) -> bytes:
    i = int(round(v * (1 << fb)))
    return (i & 0xFFFFFF).to_bytes(3, "little")


def _smallest_three(q_xyzw) -> bytes:
    q = [c / math.sqrt(sum(x * x for x in q_xyzw)) for c in q_xyzw]
    big = max(range(4), key=lambda i: abs(q[i]))
    word = big
    for i in range(4):
        if i != big:
            sign = int((q[i] < 0) != (q[big] < 0))
            word = (word << 10) | (sign << 9) | int(511 * abs(q[i]) / math.sqrt(0.5) + 0.5)
    return struct.pack("<I", word)


def _hand_file(splats: list[dict], version: int, sh_degree: int, fb: int = 12) -> bytes:
    n, k = len(splats), (sh_degree + 1) ** 2 - 1
    out = struct.pack("<IIIBBBB", 0x5053474E, version, n, sh_degree, fb, 0, 0)
    out += b"".join(_fixed24(c, fb) for s in splats for c in s["pos"])
    out += bytes(s["alpha"] for s in splats)
    out += bytes(c for s in splats for c in s["rgb"])
    out += bytes(c for s in splats for c in s["scale"])
    for s in splats:
        x, y, z, w = s["q"]
        if version == 2:
            f = 127.5 if w >= 0 else -127.5
            out += bytes(int(round(c * f + 127.5)) for c in (x, y, z))
        else:
            out += _smallest_three(s["q"])
    out += bytes(c for s in splats for coeff in s["sh"][:k] for c in coeff)
    return gzip.compress(out)


def _splats(rng, sh_degree: int) -> list[dict]:
    out = []
    for _ in range(6):
        q = rng.normal(size=4)
        out.append(dict(pos=rng.uniform(-5, 5, 3).tolist(), alpha=int(rng.integers(1, 255)),
                        rgb=rng.integers(0, 256, 3).tolist(), scale=rng.integers(0, 256, 3).tolist(),
                        q=(q / np.linalg.norm(q)).tolist(),
                        sh=rng.integers(0, 256, (15, 3)).tolist()))
    return out


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("sh_degree", [0, 1, 3])
def test_reads_an_independently_written_file(tmp_path, version, sh_degree):
    rng = np.random.default_rng(version * 10 + sh_degree)
    splats = _splats(rng, sh_degree)
    (tmp_path / "hand.spz").write_bytes(_hand_file(splats, version, sh_degree))
    g = read_spz(tmp_path / "hand.spz")
    assert len(g) == 6 and g.sh_degree == sh_degree
    pos = np.array([s["pos"] for s in splats])
    np.testing.assert_allclose(g.means, pos @ M.T, atol=0.5 / 4096 + 1e-6)
    alpha = np.array([s["alpha"] for s in splats]) / 255
    np.testing.assert_allclose(g.opacities, alpha, rtol=1e-5)
    dc = (np.array([s["rgb"] for s in splats]) / 255 - 0.5) / 0.15
    np.testing.assert_allclose(g.sh[:, 0], dc, atol=1e-5)
    np.testing.assert_allclose(g.log_scales, np.array([s["scale"] for s in splats]) / 16 - 10, atol=1e-5)
    # rotation: R_world = M · R_file (scipy's own quaternion convention is xyzw)
    q = np.array([s["q"] for s in splats])
    if version == 2:  # what the 3 bytes hold: xyz of the w ≥ 0 quaternion, w rebuilt
        q = np.where(q[:, 3:] < 0, -q, q)
        xyz = np.round(q[:, :3] * 127.5 + 127.5) / 127.5 - 1
        q = np.concatenate([xyz, np.sqrt(np.maximum(0, 1 - (xyz ** 2).sum(1)))[:, None]], axis=1)
    R_file = Rotation.from_quat(q).as_matrix()
    R_read = Rotation.from_quat(g.quats[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(R_read, M @ R_file, atol=1e-5 if version == 2 else 0.003)
    if sh_degree:  # view-dependent colour along d in the file = along M·d in Tessera's world
        k = (sh_degree + 1) ** 2
        rest = (np.array([s["sh"][: k - 1] for s in splats]) - 128) / 128
        sh_file = np.concatenate([dc[:, None], rest], axis=1)
        d = rng.normal(size=(40, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        colour_file = np.einsum("dk,nkc->ndc", sh_basis(sh_degree, d), sh_file)
        colour_read = np.einsum("dk,nkc->ndc", sh_basis(sh_degree, d @ M.T), g.sh)
        np.testing.assert_allclose(colour_read, colour_file, atol=1e-4)


def test_opacity_bytes_0_and_255_stay_finite(tmp_path):
    s = _splats(np.random.default_rng(0), 0)[:2]
    s[0]["alpha"], s[1]["alpha"] = 0, 255
    (tmp_path / "edge.spz").write_bytes(_hand_file(s, 3, 0))
    assert np.isfinite(read_spz(tmp_path / "edge.spz").opacity_logits).all()


# --- bad files: one line naming the file --------------------------------------------------

def _bad_files(tmp_path) -> dict:
    good = _hand_file(_splats(np.random.default_rng(1), 1), 3, 1)
    raw = gzip.decompress(good)
    return {
        "truncated.spz": (good[: len(good) // 2], "truncated or corrupt"),
        "short-payload.spz": (gzip.compress(raw[:-7]), "truncated or corrupt"),
        "magic.spz": (gzip.compress(b"XXXX" + raw[4:]), "wrong magic"),
        "plain.spz": (b"ply\nformat binary_little_endian 1.0\n", "no gzip stream"),
        "v4.spz": (struct.pack("<IIIBBBB", 0x5053474E, 4, 0, 0, 12, 0, 0) + bytes(16), "version 4"),
        "v9.spz": (gzip.compress(raw[:4] + struct.pack("<I", 9) + raw[8:]), "version 9"),
        "deg4.spz": (gzip.compress(raw[:12] + bytes([4]) + raw[13:]), "SH degree 4"),
        "empty.spz": (b"", "no gzip stream"),
    }


def test_bad_files_raise_naming_the_file(tmp_path):
    for name, (data, message) in _bad_files(tmp_path).items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(TesseraError) as e:
            read_spz(tmp_path / name)
        assert name in str(e.value) and message in str(e.value), (name, str(e.value))
        assert "\n" not in str(e.value)


def test_cli_info_reads_spz_and_refuses_a_bad_one(tmp_path, root):
    g = Gaussians.random(20, sh_degree=2, seed=3)
    write_spz(tmp_path / "g.spz", g)
    (tmp_path / "bad.spz").write_bytes(b"\x1f\x8b\x08\x00garbage")
    ok = subprocess.run([sys.executable, "-m", "core", "info", str(tmp_path / "g.spz")], cwd=root,
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert ".spz (version 3): 20 Gaussians, SH degree 2" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "core", "info", str(tmp_path / "bad.spz")], cwd=root,
                         capture_output=True, text=True)
    assert bad.returncode == 2
    assert "bad.spz" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_write_refuses_out_of_range_and_leaves_nothing(tmp_path):
    g = Gaussians.random(5, seed=0)
    g.means[0] = (1e7, 0, 0)
    with pytest.raises(TesseraError, match="beyond the .spz range"):
        write_spz(tmp_path / "far.spz", g)
    assert list(tmp_path.iterdir()) == []


# --- a peer library (gsply, pure numpy/numba; raw file values, no frame conversion) -------

def test_interoperates_with_gsply(tmp_path):
    gsply_spz = pytest.importorskip("gsply.spz")
    g = Gaussians.random(400, sh_degree=3, seed=5)
    g.sh[:, 1:] *= 0.3
    write_spz(tmp_path / "ours.spz", g)
    theirs = gsply_spz.read_spz(tmp_path / "ours.spz")  # the file's own (RUB) values
    f = _in_file_frame(g)
    np.testing.assert_allclose(theirs.means, f.means, atol=0.5 / 4096 + 1e-6)
    np.testing.assert_allclose(theirs.scales, f.log_scales, atol=0.5 / 16 + 1e-5)
    assert np.abs((np.asarray(theirs.quats) * (f.quats / np.linalg.norm(f.quats, axis=1, keepdims=True))).sum(1)
                  ).min() > 1 - 1e-5
    np.testing.assert_allclose(np.asarray(theirs.sh0).reshape(-1, 3), f.sh[:, 0], atol=0.5 / (0.15 * 255) + 1e-5)
    np.testing.assert_allclose(theirs.shN, np.clip(f.sh[:, 1:], -1, 127 / 128), atol=8.5 / 128 + 1e-5)

    gsply_spz.write_spz(tmp_path / "theirs.spz", theirs)  # and back: their writer, our reader
    back = read_spz(tmp_path / "theirs.spz")
    np.testing.assert_allclose(back.means, g.means, atol=1 / 4096 + 1e-6)
    np.testing.assert_allclose(back.opacities, g.opacities, atol=1 / 255 + 1e-6)
    np.testing.assert_allclose(back.log_scales, g.log_scales, atol=1 / 16 + 1e-5)
