"""3DGS PLY: round-trips at every SH degree, an independent reader/writer, bad input."""

import numpy as np
import plyfile
import pytest

from core.errors import TesseraError
from core.gaussians import Gaussians
from core.io.ply import property_names, read_ply, write_ply


def assert_same(a: Gaussians, b: Gaussians):
    for name in ("means", "quats", "log_scales", "opacity_logits", "sh"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("ascii", [False, True])
def test_roundtrip(tmp_path, degree, ascii):
    g = Gaussians.random(57, sh_degree=degree, seed=degree)
    write_ply(tmp_path / "g.ply", g, ascii=ascii)
    back = read_ply(tmp_path / "g.ply")
    assert back.sh_degree == degree
    assert_same(g, back)


def test_names_and_values_seen_by_plyfile(tmp_path):
    g = Gaussians.random(20, sh_degree=2, seed=3)
    write_ply(tmp_path / "g.ply", g)
    ply = plyfile.PlyData.read(str(tmp_path / "g.ply"))
    assert not ply.text and ply.byte_order == "<"
    v = ply["vertex"]
    names = [p.name for p in v.properties]
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert names[-8:] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    assert names == property_names(2) and len(names) == 9 + 24 + 8
    assert all(p.val_dtype == "f4" for p in v.properties)
    # channel-major f_rest: f_rest_{c·8 + j} is coefficient j+1 of channel c (degree 2: K-1 = 8)
    for c in range(3):
        for j in range(8):
            np.testing.assert_array_equal(v[f"f_rest_{c * 8 + j}"], g.sh[:, j + 1, c])
    np.testing.assert_array_equal(v["rot_0"], g.quats[:, 0])  # w first
    np.testing.assert_array_equal(v["scale_1"], g.log_scales[:, 1])


@pytest.mark.parametrize("text", [False, True])
def test_reads_plyfile_writer_output(tmp_path, text):
    rng = np.random.default_rng(5)
    n, n_rest = 11, 9  # degree 1
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(n_rest)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    arr = np.empty(n, dtype=[(k, "f4") for k in names])
    for k in names:
        arr[k] = rng.normal(size=n)
    el = plyfile.PlyElement.describe(arr, "vertex")
    plyfile.PlyData([el], text=text).write(str(tmp_path / "ext.ply"))
    g = read_ply(tmp_path / "ext.ply")
    assert len(g) == n and g.sh_degree == 1
    np.testing.assert_allclose(g.means[:, 2], arr["z"], rtol=1e-6)
    np.testing.assert_allclose(g.sh[:, 2, 1], arr["f_rest_4"], rtol=1e-6)  # channel 1, coeff 2
    np.testing.assert_allclose(g.quats[:, 3], arr["rot_3"], rtol=1e-6)


def test_reads_big_endian_and_double(tmp_path):
    g = Gaussians.random(5, seed=1)
    arr = np.empty(5, dtype=[(k, ">f8") for k in property_names(0)])
    for k in arr.dtype.names:
        arr[k] = 0.0
    arr["x"], arr["opacity"], arr["rot_0"] = g.means[:, 0], g.opacity_logits, 1.0
    plyfile.PlyData([plyfile.PlyElement.describe(arr, "vertex")], byte_order=">").write(str(tmp_path / "be.ply"))
    back = read_ply(tmp_path / "be.ply")
    np.testing.assert_allclose(back.means[:, 0], g.means[:, 0], rtol=1e-6)
    np.testing.assert_allclose(back.opacity_logits, g.opacity_logits, rtol=1e-6)


def test_truncated(tmp_path):
    write_ply(tmp_path / "g.ply", Gaussians.random(10))
    data = (tmp_path / "g.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(data[:-20])
    with pytest.raises(TesseraError, match=r"t\.ply.*truncated"):
        read_ply(tmp_path / "t.ply")


def test_truncated_ascii(tmp_path):
    write_ply(tmp_path / "g.ply", Gaussians.random(10), ascii=True)
    lines = (tmp_path / "g.ply").read_text().splitlines()
    (tmp_path / "t.ply").write_text("\n".join(lines[:-3]))
    with pytest.raises(TesseraError, match="truncated"):
        read_ply(tmp_path / "t.ply")


@pytest.mark.parametrize("header,match", [
    ("ply\nformat binary_little_endian 1.0\nelement vertex x\nend_header\n", "count"),
    ("ply\nformat weird 1.0\nelement vertex 0\nend_header\n", "unsupported PLY format"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty floaty x\nend_header\n", "malformed PLY property"),
    ("ply\nformat ascii 1.0\nelement vertex 1\n", "end_header"),
    ("hello", "not a PLY"),
])
def test_malformed_header(tmp_path, header, match):
    (tmp_path / "m.ply").write_bytes(header.encode())
    with pytest.raises(TesseraError, match=match):
        read_ply(tmp_path / "m.ply")


def test_sh_count_matching_no_degree(tmp_path):
    names = [n for n in property_names(1) if n != "f_rest_8"]  # 8 f_rest: no degree
    arr = np.zeros(3, dtype=[(k, "f4") for k in names])
    plyfile.PlyData([plyfile.PlyElement.describe(arr, "vertex")]).write(str(tmp_path / "sh.ply"))
    with pytest.raises(TesseraError, match="8 f_rest properties match no SH degree"):
        read_ply(tmp_path / "sh.ply")


def test_mesh_ply_is_not_3dgs(tmp_path):
    import trimesh

    trimesh.creation.box().export(tmp_path / "box.ply")
    with pytest.raises(TesseraError, match="not a 3DGS PLY"):
        read_ply(tmp_path / "box.ply")


def test_non_finite_values(tmp_path):
    g = Gaussians.random(10)
    table_path = tmp_path / "nan.ply"
    write_ply(table_path, g)
    data = bytearray(table_path.read_bytes())
    header_end = data.index(b"end_header\n") + len(b"end_header\n")
    data[header_end + 4 * 62 * 0 + 8: header_end + 12] = np.float32(np.nan).tobytes()  # z of splat 0
    table_path.write_bytes(bytes(data))
    with pytest.raises(TesseraError, match="non-finite means"):
        read_ply(table_path)


def test_failed_write_leaves_nothing(tmp_path):
    g = Gaussians.random(4)
    g.sh[0, 0, 0] = np.inf
    with pytest.raises(TesseraError, match="non-finite sh"):
        write_ply(tmp_path / "bad.ply", g)
    assert list(tmp_path.iterdir()) == []


def test_missing_file(tmp_path):
    with pytest.raises(TesseraError, match="cannot read"):
        read_ply(tmp_path / "nope.ply")
