"""Register to Active (a ``python -m core register`` job) and Merge Gaussians in Blender."""

from __future__ import annotations

import numpy as np
import pytest
from mathutils import Matrix

import bpy
from core.gaussians import rotation_from_quat
from core.io.ply import write_ply
from core.register.rigid import make_transform, rotation_error_deg
from tests.addon.helpers import addon_module, select
from tests.helpers.fields import surface_field


@pytest.fixture
def registration(tessera):
    yield from addon_module(tessera, "registration")


def gaussians_objects(tmp_path, n=5000, degree1=False):
    g = surface_field(n, floaters=100)
    if degree1:
        rng = np.random.default_rng(0)
        g.sh = np.concatenate([g.sh, rng.normal(0, 0.3, (len(g), 3, 3)).astype(np.float32)], axis=1)
    write_ply(tmp_path / "field.ply", g)
    objs = []
    for name in ("source", "target"):
        assert bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "field.ply")) == {"FINISHED"}
        objs.append(bpy.context.active_object)
        objs[-1].name = name
    return g, objs


def test_register_moves_the_selected_object_onto_the_active_one(tessera, registration, tmp_path):
    _, (source, target) = gaussians_objects(tmp_path)
    moved = make_transform(rotation_from_quat([0.4, -0.3, 0.8, 0.2]), [1.5, -2.0, 0.7])
    target.matrix_world = Matrix(make_transform(rotation_from_quat([1, 0.1, 0, 0]), [0, 0, 1]).tolist())
    source.matrix_world = Matrix(moved.tolist())
    select(target, source)
    assert bpy.ops.tessera.register_gaussians.poll()
    before = np.array(source.matrix_world)
    assert bpy.ops.tessera.register_gaussians() == {"FINISHED"}
    # the same splats: aligned when the source's matrix equals the target's
    M, T = np.array(source.matrix_world), np.array(target.matrix_world)
    assert rotation_error_deg(M, T) < 0.1 and np.linalg.norm(M[:3, 3] - T[:3, 3]) < 3e-3
    np.testing.assert_allclose(np.array(source["tessera_matrix_before_register"]).reshape(4, 4), before, atol=1e-6)
    assert registration.current_job(bpy.context.scene) is None


def test_register_needs_two_gaussians_objects(tessera, registration, tmp_path):
    _, (source, target) = gaussians_objects(tmp_path, n=500)
    select(target)
    assert not bpy.ops.tessera.register_gaussians.poll()
    with pytest.raises(Exception, match="exactly one other"):
        registration.start(bpy.context)


def test_a_failed_registration_leaves_the_object_where_it_was(tessera, registration, tmp_path):
    g, (source, target) = gaussians_objects(tmp_path, n=3000)
    x = np.array([v.co.x for v in source.data.vertices])
    # the source keeps one end of the object, the target the other: nothing in common
    bpy.context.view_layer.objects.active = source
    for name, keep in (("source", x < -0.2), ("target", x > 0.2)):
        obj = bpy.data.objects[name]
        import bmesh

        bm = bmesh.new()
        bm.from_mesh(obj.data)
        bm.verts.ensure_lookup_table()
        bmesh.ops.delete(bm, geom=[v for v, k in zip(bm.verts, keep) if not k], context="VERTS")
        bm.to_mesh(obj.data)
        bm.free()
    select(target, source)
    before = np.array(source.matrix_world)
    with pytest.raises(RuntimeError, match="registration of source to target: registration failed"):
        bpy.ops.tessera.register_gaussians()
    np.testing.assert_array_equal(np.array(source.matrix_world), before)
    assert "tessera_matrix_before_register" not in source


def test_merge_carries_each_object_by_its_transform(tessera, registration, tmp_path):
    g, (a, b) = gaussians_objects(tmp_path, n=400, degree1=True)
    T = make_transform(rotation_from_quat([0.7, 0.2, -0.5, 0.3]), [2.0, 0.0, -1.0], 1.5)
    b.matrix_world = Matrix(T.tolist())
    select(a, b)
    assert bpy.ops.tessera.merge_gaussians() == {"FINISHED"}
    merged = bpy.context.active_object
    assert "a" not in bpy.data.objects and len(merged.data.vertices) == 2 * len(g)
    from importlib import import_module

    got = import_module(f"{tessera.__name__}.addon.gaussians_object").gaussians_from_object(merged)
    expected = g.transformed(T)  # core's own transform of the SH, rotations and scales
    half = slice(len(g), None) if np.allclose(got.means[:len(g)], g.means, atol=1e-5) else slice(0, len(g))
    np.testing.assert_allclose(got.means[half], expected.means, atol=1e-4)
    np.testing.assert_allclose(got.sh[half], expected.sh, atol=1e-4)
    np.testing.assert_allclose(got.log_scales[half], expected.log_scales, atol=1e-4)
    np.testing.assert_allclose(np.array(merged.matrix_world), np.eye(4))


def test_merge_then_export_equals_separate_exports_concatenated(tessera, registration, tmp_path):
    """#17: two objects with different rotations, translations and uniform scales."""
    from core.io.ply import read_ply

    g, (a, b) = gaussians_objects(tmp_path, n=300, degree1=True)
    a.matrix_world = Matrix(make_transform(rotation_from_quat([0.9, -0.3, 0.2, 0.1]), [0.4, 1.0, -0.2], 0.6).tolist())
    b.matrix_world = Matrix(make_transform(rotation_from_quat([0.3, 0.5, 0.7, -0.4]), [-1.5, 0.2, 2.0], 1.8).tolist())
    bpy.context.view_layer.update()
    parts = []
    for o in (a, b):
        select(o)
        assert bpy.ops.tessera.export_gaussians(filepath=str(tmp_path / f"{o.name}.ply")) == {"FINISHED"}
        parts.append(read_ply(tmp_path / f"{o.name}.ply"))
    select(a, b)
    assert bpy.ops.tessera.merge_gaussians() == {"FINISHED"}
    assert bpy.ops.tessera.export_gaussians(filepath=str(tmp_path / "merged.ply")) == {"FINISHED"}
    got = read_ply(tmp_path / "merged.ply")
    sign = lambda q: q * np.where(q[:, :1] < 0, -1, 1) / np.linalg.norm(q, axis=1, keepdims=True)  # noqa: E731
    for field in ("means", "quats", "log_scales", "sh", "opacity_logits"):
        want = np.concatenate([getattr(p, field) for p in parts])
        have = getattr(got, field)
        if field == "quats":
            want, have = sign(want), sign(have)
        np.testing.assert_allclose(have, want, atol=1e-5, err_msg=field)


def test_apply_transform_bakes_the_matrix_into_the_splats(tessera, registration, tmp_path):
    g, (a, b) = gaussians_objects(tmp_path, n=300, degree1=True)
    T = make_transform(rotation_from_quat([0.2, 0.9, -0.3, 0.1]), [0.5, -1.0, 2.0], 0.7)
    a.matrix_world = Matrix(T.tolist())
    select(a)
    before = tmp_path / "before.ply"
    assert bpy.ops.tessera.export_gaussians(filepath=str(before)) == {"FINISHED"}  # world space
    assert bpy.ops.tessera.apply_gaussians_transform() == {"FINISHED"}
    np.testing.assert_allclose(np.array(a.matrix_world), np.eye(4), atol=1e-7)
    from importlib import import_module

    got = import_module(f"{tessera.__name__}.addon.gaussians_object").gaussians_from_object(a)
    expected = g.transformed(T)
    np.testing.assert_allclose(got.means, expected.means, atol=1e-5)
    np.testing.assert_allclose(got.sh, expected.sh, atol=1e-5)
    np.testing.assert_allclose(got.log_scales, expected.log_scales, atol=1e-5)
    after = tmp_path / "after.ply"  # the object exports the same splats as before the apply
    assert bpy.ops.tessera.export_gaussians(filepath=str(after)) == {"FINISHED"}
    from core.io.ply import read_ply

    x, y = read_ply(before), read_ply(after)
    np.testing.assert_allclose(y.means, x.means, atol=1e-5)
    np.testing.assert_allclose(y.sh, x.sh, atol=1e-5)
    assert a.modifiers.get("Tessera Gaussians") is not None and len(a.data.materials) == 1
