"""Import Gaussians: PLY (SH 0-3), .splat and .spz files become one-vertex-per-splat objects."""

from __future__ import annotations

import numpy as np
import pytest

import bpy
from core.gaussians import Gaussians
from core.io.ply import write_ply
from core.io.splat import write_splat
from tests.addon.helpers import object_names, remove_objects


@pytest.fixture
def new_objects():
    """Names of the objects a test creates; they are removed afterwards."""
    before = object_names()
    created = set()
    yield lambda: created.update(object_names() - before) or sorted(object_names() - before)
    remove_objects(object_names() - before)


def attribute(mesh, name: str, field: str, width: int) -> np.ndarray:
    data = mesh.attributes[name].data
    out = np.empty(len(data) * width, np.float32)
    data.foreach_get(field, out)
    return out.reshape(len(data), width)


def srgb_to_linear(c):
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_import_ply_attributes(tessera, tmp_path, new_objects, degree):
    g = Gaussians.random(37, sh_degree=degree, seed=degree)
    write_ply(tmp_path / "g.ply", g)
    assert bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "g.ply")) == {"FINISHED"}
    (name,) = new_objects()
    obj = bpy.data.objects[name]
    mesh = obj.data
    assert len(mesh.vertices) == len(g) and np.allclose(np.array(obj.matrix_world), np.eye(4))
    np.testing.assert_allclose(attribute(mesh, "position", "vector", 3), g.means, atol=1e-6)
    np.testing.assert_allclose(attribute(mesh, "opacity", "value", 1)[:, 0], g.opacities, rtol=1e-5)
    np.testing.assert_allclose(attribute(mesh, "scale", "vector", 3), g.scales, rtol=1e-5)
    q = g.quats / np.linalg.norm(g.quats, axis=1, keepdims=True)
    np.testing.assert_allclose(attribute(mesh, "rotation", "value", 4), q, atol=1e-6)
    rgba = attribute(mesh, "color", "color", 4)
    np.testing.assert_allclose(rgba[:, :3], srgb_to_linear(np.clip(g.base_colors, 0, 1)), atol=1e-5)
    for k in range(g.sh.shape[1]):
        np.testing.assert_allclose(attribute(mesh, f"sh_{k}", "vector", 3), g.sh[:, k], atol=1e-6)
    assert f"sh_{g.sh.shape[1]}" not in mesh.attributes
    assert obj.modifiers[0].type == "NODES" and obj.modifiers[0].node_group.name == "Tessera Gaussians"
    assert mesh.materials[0].name == "Tessera Gaussian"
    assert bpy.context.scene.cycles.transparent_max_bounces >= 256, "deep splat stacks need many"


def test_modifier_instances_one_splat_per_point_and_density_thins(tessera, tmp_path, new_objects):
    write_ply(tmp_path / "g.ply", Gaussians.random(400, seed=1))
    bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "g.ply"))
    obj = bpy.data.objects[new_objects()[0]]
    mod = obj.modifiers[0]
    assert obj.tessera_preview.enabled and not mod.show_viewport and mod.show_render  # preview on at import
    obj.tessera_preview.enabled = False  # the instanced display comes back in the viewport
    assert mod.show_viewport
    density = next(i.identifier for i in mod.node_group.interface.items_tree if i.name == "Density")

    def instances() -> int:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        return sum(1 for d in depsgraph.object_instances
                   if d.is_instance and d.parent is not None and d.parent.original == obj)

    assert instances() == 400
    mod[density] = 0.25
    obj.data.update()
    assert 60 < instances() < 140


def test_import_splat(tessera, tmp_path, new_objects):
    g = Gaussians.random(20, seed=2)
    write_splat(tmp_path / "g.splat", g)
    assert bpy.ops.tessera.import_gaussians(filepath=str(tmp_path / "g.splat")) == {"FINISHED"}
    mesh = bpy.data.objects[new_objects()[0]].data
    pos = attribute(mesh, "position", "vector", 3)
    order = np.lexsort(pos.T)  # .splat reorders splats by size × opacity
    np.testing.assert_allclose(pos[order], g.means[np.lexsort(g.means.T)], atol=1e-6)


def _mesh_ply(path):
    import trimesh

    trimesh.creation.box().export(path)


def _truncated_ply(path):
    write_ply(path, Gaussians.random(50))
    path.write_bytes(path.read_bytes()[:-100])


class Stub:
    """Stands in for the operator instance so a test sees ``execute``'s return and reports."""

    def __init__(self, **props):
        self.__dict__.update(props)
        self.reports = []

    def report(self, kind, message):
        self.reports.append((kind, message))


def operator_class(tessera, module: str, name: str):
    import importlib

    return getattr(importlib.import_module(f"{tessera.__name__}.addon.operators.{module}"), name)


@pytest.mark.parametrize("make,expect", [
    (_mesh_ply, "not a 3DGS PLY"), (_truncated_ply, "truncated"),
    (lambda p: p.write_bytes(b"hello"), "not a PLY"), (lambda p: p.write_bytes(b"x" * 33), "not a .splat"),
    (None, "no file given"), (lambda p: None, "cannot read"),
    (lambda p: p.write_bytes(b"\x1f\x8b\x08\x00broken"), "truncated or corrupt .spz"),
])
def test_bad_input_is_reported_and_creates_nothing(tessera, tmp_path, new_objects, make, expect):
    suffix = {"not a .splat": ".splat", "truncated or corrupt .spz": ".spz"}.get(expect, ".ply")
    path = tmp_path / f"bad{suffix}"
    if make is not None:
        make(path)
    filepath = str(path) if make is not None else ""
    before = (len(bpy.data.meshes), len(bpy.data.objects))
    # Through bpy.ops, an ERROR report becomes a RuntimeError carrying the message.
    with pytest.raises(RuntimeError, match=expect) as err:
        bpy.ops.tessera.import_gaussians(filepath=filepath)
    assert "Traceback" not in str(err.value)
    if make is not None:
        assert str(path) in str(err.value), "the message names the file"
    # Called directly, execute returns CANCELLED after one error report.
    op = Stub(filepath=filepath)
    cls = operator_class(tessera, "import_gaussians", "TESSERA_OT_import_gaussians")
    assert cls.execute(op, bpy.context) == {"CANCELLED"}
    assert [k for k, _ in op.reports] == [{"ERROR"}] and expect in op.reports[0][1]
    assert (len(bpy.data.meshes), len(bpy.data.objects)) == before and not new_objects()
