"""COLMAP models ↔ cameras through pycolmap, checked against pycolmap's own projection."""

import numpy as np
import pycolmap
import pytest

from core.errors import TesseraError
from core.io.colmap import SparseModel, read_colmap, write_colmap
from core.io.transforms import Frame
from tests.helpers.scenes import ring_cameras


def model(tmp_path, distorted):
    cams = ring_cameras(4, distorted=distorted)
    if distorted:
        cams[0].dist[4] = 0.003  # k3: needs FULL_OPENCV
    frames = [Frame(tmp_path / "images" / f"{i:02d}.png", c) for i, c in enumerate(cams)]
    rng = np.random.default_rng(0)
    return SparseModel(frames, rng.normal(size=(30, 3)), rng.integers(0, 255, (30, 3), dtype=np.uint8))


@pytest.mark.parametrize("text", [False, True])
@pytest.mark.parametrize("distorted", [False, True])
def test_roundtrip(tmp_path, text, distorted):
    m = model(tmp_path, distorted)
    write_colmap(tmp_path / "sparse" / "0", m, tmp_path / "images", text=text)
    back = read_colmap(tmp_path / "sparse" / "0", tmp_path / "images")
    assert [f.image_path for f in back.frames] == [f.image_path.resolve() for f in m.frames]
    for a, b in zip(m.frames, back.frames):
        np.testing.assert_allclose(b.camera.K, a.camera.K)
        np.testing.assert_allclose(b.camera.dist, a.camera.dist)
        np.testing.assert_allclose(b.camera.cam_from_world, a.camera.cam_from_world, atol=1e-9)
    np.testing.assert_allclose(back.points, m.points)
    np.testing.assert_array_equal(back.colors, m.colors)


def test_pixels_agree_with_pycolmap(tmp_path):
    m = model(tmp_path, distorted=True)
    write_colmap(tmp_path / "sparse", m, tmp_path / "images")
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse"))
    for image_id, f in zip(sorted(rec.images), m.frames):
        im = rec.images[image_id]
        ours, _ = f.camera.project(m.points)
        theirs = np.array([im.project_point(p) for p in m.points])
        np.testing.assert_allclose(ours, theirs, atol=1e-6)


def test_not_a_model(tmp_path):
    with pytest.raises(TesseraError, match="not a COLMAP model"):
        read_colmap(tmp_path)
    (tmp_path / "cameras.txt").write_text("1 GARBAGE 10\n")
    with pytest.raises(TesseraError, match="cannot read COLMAP model"):
        read_colmap(tmp_path)


@pytest.mark.parametrize("text", [False, True])
def test_numpy_points_reader_matches_pycolmap(tmp_path, text):
    from core.io.colmap_points import read_points3d

    m = model(tmp_path, distorted=False)
    write_colmap(tmp_path / "sparse", m, tmp_path / "images", text=text)
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse"))
    xyz, rgb = read_points3d(tmp_path / "sparse")
    ids = sorted(rec.points3D)
    np.testing.assert_allclose(xyz, [rec.points3D[i].xyz for i in ids])
    np.testing.assert_array_equal(rgb, [rec.points3D[i].color for i in ids])


def test_numpy_points_reader_with_tracks(tmp_path):
    """Records with tracks of varying length, written by hand in COLMAP's binary layout."""
    import struct

    from core.io.colmap_points import read_points3d

    rng = np.random.default_rng(1)
    xyz, rgb = rng.normal(size=(6, 3)), rng.integers(0, 255, (6, 3), dtype=np.uint8)
    blob = struct.pack("<Q", 6)
    for i in range(6):
        track = [(j + 1, 7 * j) for j in range(i % 4)]
        blob += struct.pack("<Q3d3BdQ", i + 1, *xyz[i], *rgb[i], 0.5, len(track))
        blob += b"".join(struct.pack("<II", *t) for t in track)
    (tmp_path / "points3D.bin").write_bytes(blob)
    got_xyz, got_rgb = read_points3d(tmp_path)
    np.testing.assert_array_equal(got_xyz, xyz)
    np.testing.assert_array_equal(got_rgb, rgb)
    (tmp_path / "points3D.bin").write_bytes(blob[:-5])
    with pytest.raises(TesseraError, match="truncated"):
        read_points3d(tmp_path)


def test_text_writer_needs_no_pycolmap(tmp_path):
    """The add-on writes text models inside Blender, where pycolmap is absent."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['pycolmap'] = None\n"
            "import numpy as np\n"
            "from core.io.colmap import SparseModel, write_colmap\n"
            "from core.io.transforms import Frame\n"
            "from tests.helpers.scenes import ring_cameras\n"
            "from pathlib import Path\n"
            f"root = Path({str(tmp_path)!r})\n"
            "frames = [Frame(root / 'images' / f'{i}.png', c) for i, c in enumerate(ring_cameras(3))]\n"
            "write_colmap(root / 'sparse', SparseModel(frames, np.ones((2, 3)), np.zeros((2, 3), np.uint8)),"
            " root / 'images', text=True)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    back = read_colmap(tmp_path / "sparse", tmp_path / "images")
    assert len(back.frames) == 3 and back.points.shape == (2, 3)


@pytest.mark.parametrize("name", ["cameras.bin", "images.bin", "points3D.bin"])
def test_corrupt_binary_model_names_the_file(tmp_path, name):
    m = model(tmp_path, distorted=False)
    write_colmap(tmp_path / "sparse", m, tmp_path / "images")
    p = tmp_path / "sparse" / name
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    with pytest.raises(TesseraError, match="cannot read COLMAP model") as e:
        read_colmap(tmp_path / "sparse", tmp_path / "images")
    assert str(e.value).startswith(str(p))


def test_corrupt_text_model_names_the_file(tmp_path):
    (tmp_path / "cameras.txt").write_text("1 GARBAGE 10\n")
    with pytest.raises(TesseraError) as e:
        read_colmap(tmp_path)
    assert str(e.value).startswith(str(tmp_path / "cameras.txt"))
