""".splat: 32 bytes a splat in the web viewers' layout, read back within quantisation."""

import struct

import numpy as np
import pytest

from core.errors import TesseraError
from core.gaussians import SH_C0, Gaussians
from core.io.splat import read_splat, write_splat


def test_layout_of_one_splat(tmp_path):
    g = Gaussians(
        means=np.array([[1.0, -2.0, 3.5]], np.float32),
        quats=np.array([[2.0, 0.0, 0.0, 0.0]], np.float32),  # unnormalised identity
        log_scales=np.log(np.array([[0.1, 0.2, 0.4]], np.float32)),
        opacity_logits=np.array([0.0], np.float32),  # opacity 0.5
        sh=np.array([[[0.5 / SH_C0, 0.0, -0.5 / SH_C0]]], np.float32),  # RGB 1, 0.5, 0
    )
    write_splat(tmp_path / "one.splat", g)
    data = (tmp_path / "one.splat").read_bytes()
    assert len(data) == 32
    fields = struct.unpack("<3f3f4B4B", data)
    np.testing.assert_allclose(fields[0:3], [1.0, -2.0, 3.5])
    np.testing.assert_allclose(fields[3:6], [0.1, 0.2, 0.4], rtol=1e-6)
    assert fields[6:10] == (255, 128, 0, 128)
    assert fields[10:14] == (255, 128, 128, 128)  # w=1 → 1·128+128 clipped to 255


def test_roundtrip_within_quantisation(tmp_path):
    g = Gaussians.random(300, seed=2)
    g.sh = np.clip(g.sh, -0.5 / SH_C0, 0.5 / SH_C0)  # colours representable in [0, 1]
    write_splat(tmp_path / "g.splat", g)
    assert (tmp_path / "g.splat").stat().st_size == 32 * 300
    back = read_splat(tmp_path / "g.splat")
    order = np.argsort(-np.exp(g.log_scales.sum(1)) * g.opacities, kind="stable")
    src = g.subset(order)
    np.testing.assert_array_equal(back.means, src.means)  # sorted by decreasing size × opacity
    np.testing.assert_allclose(back.log_scales, src.log_scales, atol=1e-6)
    np.testing.assert_allclose(back.opacities, src.opacities, atol=0.5 / 255 + 1e-6)
    np.testing.assert_allclose(back.base_colors, src.base_colors, atol=0.5 / 255 + 1e-6)
    q = src.quats / np.linalg.norm(src.quats, axis=1, keepdims=True)
    qb = back.quats / np.linalg.norm(back.quats, axis=1, keepdims=True)
    assert np.abs(np.sum(q * qb, axis=1)).min() > 0.995


def test_bad_size(tmp_path):
    (tmp_path / "x.splat").write_bytes(b"\0" * 33)
    with pytest.raises(TesseraError, match=r"x\.splat.*multiple of 32"):
        read_splat(tmp_path / "x.splat")
