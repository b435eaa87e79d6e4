"""Ctrl+J (Blender's Join) on Gaussians objects: the joined splats' rotations, scales and SH
are fixed to turn with their objects, so the joined object exports as the two objects
exported separately and concatenated."""

from __future__ import annotations

import numpy as np
from mathutils import Euler, Matrix, Vector

import bpy
from core.gaussians import Gaussians
from core.io.ply import read_ply, write_ply
from tests.addon.helpers import object_names, remove_objects
from tests.addon.test_export_gaussians import covariances


def imported(tmp_path, g: Gaussians, name: str):
    write_ply(tmp_path / f"{name}.ply", g)
    before = object_names()
    assert bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / f"{name}.ply")) == {"FINISHED"}
    (new,) = object_names() - before
    return bpy.data.objects[new]


def by_position(g: Gaussians) -> Gaussians:
    return g.subset(np.lexsort(np.round(g.means, 4).T))


def test_ctrl_j_keeps_every_splat_turned_with_its_object(tessera, tmp_path, capsys):
    ga, gb = Gaussians.random(60, sh_degree=1, seed=1), Gaussians.random(40, sh_degree=1, seed=2)
    a, b = imported(tmp_path, ga, "a"), imported(tmp_path, gb, "b")
    try:
        a.matrix_world = Matrix.LocRotScale(Vector((1.0, 0.0, 0.5)), Euler((0.2, 0.0, 0.4)).to_quaternion(),
                                            Vector((0.8,) * 3))
        b.matrix_world = Matrix.LocRotScale(Vector((-0.5, 2.0, 0.0)), Euler((-0.6, 0.9, 0.1)).to_quaternion(),
                                            Vector((1.6,) * 3))
        bpy.context.view_layer.update()
        want = by_position(Gaussians(*(np.concatenate([getattr(x, f) for x in (
            ga.transformed(np.array(a.matrix_world)), gb.transformed(np.array(b.matrix_world)))])
            for f in ("means", "quats", "log_scales", "opacity_logits", "sh"))))
        for o in bpy.context.view_layer.objects:
            o.select_set(o in (a, b))
        bpy.context.view_layer.objects.active = a
        assert bpy.ops.object.join() == {"FINISHED"}
        bpy.context.view_layer.update()  # the depsgraph update that the guard answers
        assert "40 splats joined with Ctrl+J turned with their objects" in capsys.readouterr().out
        assert bpy.ops.tessera.export_gaussians(filepath=str(tmp_path / "joined.ply")) == {"FINISHED"}
        got = by_position(read_ply(tmp_path / "joined.ply"))
        np.testing.assert_allclose(got.means, want.means, atol=1e-5)
        np.testing.assert_allclose(covariances(got), covariances(want), rtol=1e-4, atol=1e-8)
        np.testing.assert_allclose(got.log_scales, want.log_scales, atol=1e-5)
        np.testing.assert_allclose(got.sh, want.sh, atol=1e-5)
        np.testing.assert_allclose(got.opacity_logits, want.opacity_logits, atol=1e-4)
        bpy.context.view_layer.update()  # nothing left to fix: a second pass changes nothing
        assert "turned with their objects" not in capsys.readouterr().out
    finally:
        remove_objects([n for n in (a.name, "b") if n in bpy.data.objects])
