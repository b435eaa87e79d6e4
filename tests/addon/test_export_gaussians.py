"""Export Gaussians: the active object's splats, moved by its transform, as PLY, .splat or .spz."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from mathutils import Euler, Matrix, Vector

import bpy
from core.gaussians import Gaussians
from core.io.ply import read_ply, write_ply
from core.io.splat import read_splat
from core.io.spz import read_spz
from core.splat.sh import sh_to_color
from tests.addon.helpers import object_names, remove_objects


def covariances(g: Gaussians) -> np.ndarray:
    """[N, 3, 3] Σ = R S² Rᵀ (independent of the quaternion's sign and norm)."""
    q = g.quats / np.linalg.norm(g.quats, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                  2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                  2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1).reshape(-1, 3, 3)
    s2 = np.exp(2 * g.log_scales.astype(np.float64))
    return R @ (s2[:, :, None] * np.swapaxes(R, 1, 2))


@pytest.fixture
def imported(tessera, tmp_path):
    g = Gaussians.random(50, sh_degree=2, seed=4)
    write_ply(tmp_path / "in.ply", g)
    before = object_names()
    bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "in.ply"))
    (name,) = object_names() - before
    yield g, bpy.data.objects[name]
    remove_objects([name])


def place(obj, scale: float) -> np.ndarray:
    """Move, rotate and uniformly scale ``obj``; its world_from_object [4, 4]."""
    obj.matrix_world = Matrix.LocRotScale(Vector((0.5, -1.0, 2.0)), Euler((0.3, -0.7, 1.1)).to_quaternion(),
                                          Vector((scale,) * 3))
    bpy.context.view_layer.update()
    return np.array(obj.matrix_world)


def colors(g: Gaussians, dirs: np.ndarray) -> np.ndarray:
    """[N, 3] raw SH colour of each Gaussian along its direction ``dirs [N, 3]``."""
    return sh_to_color(g.sh_degree, torch.from_numpy(dirs), torch.from_numpy(g.sh.astype(np.float64))).numpy()


def test_export_ply_applies_the_object_transform(imported, tmp_path, capsys):
    g, obj = imported
    T = place(obj, 1.7)
    assert bpy.ops.tessera.export_gaussians(filepath=str(tmp_path / "out.ply")) == {"FINISHED"}
    assert "Warning" not in capsys.readouterr().out
    out = read_ply(tmp_path / "out.ply")
    np.testing.assert_allclose(out.means, g.means @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    A = T[:3, :3]
    np.testing.assert_allclose(covariances(out), A @ covariances(g) @ A.T, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(out.log_scales, g.log_scales + np.log(1.7), atol=1e-5)
    np.testing.assert_allclose(out.opacity_logits, g.opacity_logits, atol=1e-3)
    # view-dependent colour turns with the object: along d in world, as along R⁻¹d in the object
    R = A / 1.7
    d = np.random.default_rng(0).normal(size=(len(g), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(colors(out, d), colors(g, d @ R), atol=1e-5)
    np.testing.assert_array_equal(out.sh[:, 0], g.sh[:, 0])
    assert not np.allclose(out.sh[:, 1:], g.sh[:, 1:], atol=1e-2)


def test_export_identity_round_trips(imported, tmp_path, capsys):
    g, obj = imported
    bpy.ops.tessera.export_gaussians(filepath=str(tmp_path / "out.ply"))
    assert "Warning" not in capsys.readouterr().out
    out = read_ply(tmp_path / "out.ply")
    np.testing.assert_allclose(out.means, g.means, atol=1e-6)
    np.testing.assert_allclose(covariances(out), covariances(g), rtol=1e-4, atol=1e-9)


def test_export_splat(imported, tmp_path):
    g, obj = imported
    T = place(obj, 0.5)
    assert bpy.ops.tessera.export_gaussians(filepath=str(tmp_path / "out.splat")) == {"FINISHED"}
    out = read_splat(tmp_path / "out.splat")
    want = g.means @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(np.sort(out.means, axis=0), np.sort(want, axis=0), atol=1e-5)


def test_export_spz_then_import_it(imported, tmp_path):
    g, obj = imported
    T = place(obj, 1.3)
    assert bpy.ops.tessera.export_gaussians(filepath=str(tmp_path / "out.spz")) == {"FINISHED"}
    out = read_spz(tmp_path / "out.spz")
    np.testing.assert_allclose(out.means, g.means @ T[:3, :3].T + T[:3, 3], atol=2e-4)
    np.testing.assert_allclose(out.log_scales, g.log_scales + np.log(1.3), atol=1 / 32 + 1e-5)
    before = object_names()
    assert bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "out.spz")) == {"FINISHED"}
    (name,) = object_names() - before
    try:
        assert len(bpy.data.objects[name].data.vertices) == len(g)
    finally:
        remove_objects([name])


def test_non_uniform_scale_warns(imported, tmp_path, capsys):
    g, obj = imported
    obj.scale = (1.0, 2.0, 1.0)
    bpy.context.view_layer.update()
    assert bpy.ops.tessera.export_gaussians(filepath=str(tmp_path / "out.ply")) == {"FINISHED"}
    assert "not uniform" in capsys.readouterr().out


def test_bad_export_requests_are_reported(imported, tmp_path):
    g, obj = imported
    with pytest.raises(RuntimeError, match="must end in .ply, .splat, .spz"):
        bpy.ops.tessera.export_gaussians(filepath=str(tmp_path / "out.obj"))
    with pytest.raises(RuntimeError, match="no file given"):
        bpy.ops.tessera.export_gaussians(filepath="")
    assert not (tmp_path / "out.obj").exists()
    cube = bpy.data.objects.new("not_gaussians", bpy.data.meshes.new("m"))
    bpy.context.collection.objects.link(cube)
    bpy.context.view_layer.objects.active = cube
    try:
        assert not bpy.ops.tessera.export_gaussians.poll()
    finally:
        bpy.data.objects.remove(cube)


def test_quaternion_helpers_match_mathutils():
    from core import gaussians as t

    for angles in [(0.3, -0.7, 1.1), (math.pi, 0, 0), (0, math.pi, 0.2), (3.0, 0.1, -2.9)]:
        q = Euler(angles).to_quaternion()
        got = t.quat_from_rotation(np.array(q.to_matrix()))
        assert np.allclose(got, list(q), atol=1e-6) or np.allclose(got, -np.array(list(q)), atol=1e-6)
        p = Euler((0.1, 0.2, 0.3)).to_quaternion()
        qp = t.quat_multiply(np.array(list(q)), np.array(list(p)))
        np.testing.assert_allclose(qp, list(q @ p), atol=1e-6)
