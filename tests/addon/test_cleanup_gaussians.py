"""Cleanup in Blender: crop with a box empty, select by opacity / size / camera distance,
delete; counts and survivors equal a mask computed here point by point (mathutils), and
Ctrl+Z (``ed.undo``) restores the object."""

from __future__ import annotations

import numpy as np
import pytest
from mathutils import Euler, Matrix, Vector

import bpy
from core.gaussians import Gaussians
from core.io.ply import write_ply
from tests.addon.helpers import object_names, remove_objects, select

N = 400


@pytest.fixture
def splats(tessera, tmp_path):
    """(Gaussians, object) with the object moved, rotated and scaled by 1.5."""
    g = Gaussians.random(N, sh_degree=1, seed=7, extent=2.0)
    write_ply(tmp_path / "g.ply", g)
    before = object_names()
    assert bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "g.ply")) == {"FINISHED"}
    (name,) = object_names() - before
    obj = bpy.data.objects[name]
    obj.matrix_world = Matrix.LocRotScale(Vector((0.3, -0.2, 1.0)), Euler((0.4, 0.1, -0.8)).to_quaternion(),
                                          Vector((1.5, 1.5, 1.5)))
    bpy.context.view_layer.update()
    made = {name}
    yield g, obj, made
    remove_objects([n for n in made if n in bpy.data.objects])


def world_points(g: Gaussians, obj) -> list[Vector]:
    return [obj.matrix_world @ Vector(p) for p in g.means.tolist()]


def survivors(obj) -> np.ndarray:
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def selected(obj) -> np.ndarray:
    out = np.empty(len(obj.data.vertices), bool)
    obj.data.vertices.foreach_get("select", out)
    return out


def make_box(made, size=1.0):
    box = bpy.data.objects.new("crop_test_box", None)
    box.empty_display_type = "CUBE"
    box.empty_display_size = size
    box.matrix_world = Matrix.LocRotScale(Vector((0.5, 0.0, 1.2)), Euler((0.2, -0.5, 0.3)).to_quaternion(),
                                          Vector((1.2, 0.7, 2.0)))
    bpy.context.collection.objects.link(box)
    made.add(box.name)
    bpy.context.view_layer.update()
    return box


def run_undoable(op, **kw):
    """Run ``op`` between the undo pushes the window manager makes around an UNDO operator
    (headless ``bpy.ops`` calls push none themselves)."""
    assert "UNDO" in getattr(bpy.types, op.idname()).bl_options
    bpy.ops.ed.undo_push(message="before")
    result = op(**kw)
    bpy.ops.ed.undo_push(message="after")
    return result


@pytest.mark.parametrize("keep", ["INSIDE", "OUTSIDE"])
def test_crop_keeps_what_a_pointwise_mask_keeps_and_undo_restores(splats, keep, capsys):
    g, obj, made = splats
    box = make_box(made, size=0.8)
    inv = box.matrix_world.inverted()
    inside = np.array([max(abs(c) for c in inv @ p) <= 0.8 for p in world_points(g, obj)])
    assert 0 < inside.sum() < N
    select(obj, box)
    name = obj.name
    assert run_undoable(bpy.ops.tessera.crop_gaussians, keep=keep) == {"FINISHED"}
    want = inside if keep == "INSIDE" else ~inside
    np.testing.assert_array_equal(survivors(obj), g.means[want])
    assert f"kept {want.sum()} of {N} splats ({N - want.sum()} removed)" in capsys.readouterr().out
    bpy.ops.ed.undo()
    obj = bpy.data.objects[name]  # undo rebuilt the data: look it up again
    np.testing.assert_array_equal(survivors(obj), g.means)


def test_crop_without_a_box_is_refused_and_changes_nothing(splats):
    g, obj, _ = splats
    select(obj)
    with pytest.raises(RuntimeError, match="select a box empty"):
        bpy.ops.tessera.crop_gaussians()
    assert len(obj.data.vertices) == N


def test_add_crop_box_spans_the_splats(splats):
    g, obj, made = splats
    select(obj)
    before = object_names()
    assert bpy.ops.tessera.add_crop_box() == {"FINISHED"}
    (box_name,) = object_names() - before
    made.add(box_name)
    box = bpy.data.objects[box_name]
    inv = box.matrix_world.inverted()
    inside = np.array([max(abs(c) for c in inv @ p) <= 1.0 for p in world_points(g, obj)])
    assert 0.9 < inside.mean() < 1.0  # the 1st–99th percentile box per axis


def test_select_by_opacity_then_delete(splats, capsys):
    g, obj, _ = splats
    select(obj)
    assert bpy.ops.tessera.select_gaussians(criterion="OPACITY", threshold=0.3) == {"FINISHED"}
    want = 1 / (1 + np.exp(-g.opacity_logits.astype(np.float64))) < 0.3
    np.testing.assert_array_equal(np.flatnonzero(selected(obj)), np.flatnonzero(want))
    assert f"{want.sum()} of {N} splats selected" in capsys.readouterr().out
    name = obj.name
    assert run_undoable(bpy.ops.tessera.delete_gaussians) == {"FINISHED"}
    assert f"deleted {want.sum()} splats, {N - want.sum()} left" in capsys.readouterr().out
    np.testing.assert_array_equal(survivors(obj), g.means[~want])
    op = np.empty(len(obj.data.vertices), np.float32)
    obj.data.attributes["opacity"].data.foreach_get("value", op)
    np.testing.assert_allclose(op, 1 / (1 + np.exp(-g.opacity_logits[~want])), rtol=1e-6)
    sh1 = np.empty(len(op) * 3, np.float32)
    obj.data.attributes["sh_1"].data.foreach_get("vector", sh1)
    np.testing.assert_array_equal(sh1.reshape(-1, 3), g.sh[~want, 1])
    bpy.ops.ed.undo()
    assert len(bpy.data.objects[name].data.vertices) == N


def test_select_by_world_size_extends(splats):
    g, obj, _ = splats
    select(obj)
    bpy.ops.tessera.select_gaussians(criterion="OPACITY", threshold=0.2)
    first = selected(obj).copy()
    big = np.exp(g.log_scales.astype(np.float64)).max(axis=1) * 1.5 > 0.15  # world std: × the object's scale
    assert 0 < big.sum() < N
    bpy.ops.tessera.select_gaussians(criterion="SCALE", threshold=0.15, extend=True)
    np.testing.assert_array_equal(selected(obj), first | big)
    bpy.ops.tessera.select_gaussians(criterion="SCALE", threshold=0.15)
    np.testing.assert_array_equal(selected(obj), big)


@pytest.mark.parametrize("criterion", ["FAR", "NEAR"])
def test_select_by_distance_from_the_cameras(splats, criterion):
    g, obj, made = splats
    for i, loc in enumerate([(4.0, 0.0, 1.0), (-3.0, 2.0, 2.5)]):
        cam = bpy.data.objects.new(f"cleanup_cam_{i}", bpy.data.cameras.new(f"cleanup_cam_{i}"))
        cam.location = loc
        bpy.context.collection.objects.link(cam)
        made.add(cam.name)
    bpy.context.view_layer.update()
    centers = [o.matrix_world.translation for o in bpy.context.scene.objects if o.type == "CAMERA"]
    nearest = np.array([min((p - c).length for c in centers) for p in world_points(g, obj)])
    select(obj)
    assert bpy.ops.tessera.select_gaussians(criterion=criterion, threshold=4.0) == {"FINISHED"}
    want = nearest > 4.0 if criterion == "FAR" else nearest < 4.0
    assert 0 < want.sum() < N
    np.testing.assert_array_equal(selected(obj), want)
