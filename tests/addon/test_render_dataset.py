"""Render Dataset: the scene's cameras rendered with its own settings into a scene folder.

A tiny scene of its own (a checkered cube, three cameras rendered at 32x24 px, 2 Cycles
samples), set as the context scene with ``temp_override``. There is no event loop in bpy
module mode, so the modal operator is driven with fake events on a stand-in instance.
"""

from __future__ import annotations

import importlib
import re

import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector
from PIL import Image

import bpy
from core.info import describe
from core.io.scene import read_scene
from core.io.transforms import read_transforms
from datagen.outputs import read_depth
from tests.addon.helpers import Modal

CUBE = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
# name: location, lens (mm), sensor fit, shift x, shift y, object scale
CAMERAS = {
    "cam_b": ((4.0, -3.0, 2.0), 50.0, "AUTO", 0.0, 0.0, 1.0),
    "cam_a": ((-3.5, -3.0, 1.0), 40.0, "VERTICAL", 0.08, -0.05, 2.0),
    "cam_c": ((0.5, 4.0, 3.0), 60.0, "HORIZONTAL", -0.05, 0.1, 1.0),
}


def checkered_cube(scene):
    data = bpy.data.meshes.new("dataset_cube")
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    data.from_pydata(CUBE.tolist(), [], faces)
    mat = bpy.data.materials.new("dataset_checker")
    if getattr(mat, "node_tree", None) is None:
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    checker = nodes.new("ShaderNodeTexChecker")
    checker.inputs["Scale"].default_value = 4.0
    links.new(checker.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])
    data.materials.append(mat)
    obj = bpy.data.objects.new("dataset_cube", data)
    scene.collection.objects.link(obj)
    return obj


def add_camera(scene, name, location, lens, fit, shift_x, shift_y, scale, collection):
    data = bpy.data.cameras.new(name)
    data.lens, data.sensor_fit, data.shift_x, data.shift_y = lens, fit, shift_x, shift_y
    data.sensor_height = 20.0
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    obj.rotation_euler = (-Vector(location)).to_track_quat("-Z", "Y").to_euler()
    obj.scale = (scale, scale, scale)
    collection.objects.link(obj)
    return obj


@pytest.fixture
def scene(tessera, tmp_path):
    """A new scene as the context scene: a cube, a sky, three cameras in collection "rig"."""
    sc = bpy.data.scenes.new("dataset_test")
    sc.render.engine = "CYCLES"
    sc.cycles.device, sc.cycles.samples, sc.cycles.use_denoising = "CPU", 2, False
    sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 64, 48, 50
    sc.render.pixel_aspect_x = 1.1
    sc.world = bpy.data.worlds.new("dataset_sky")
    rig = bpy.data.collections.new("rig")
    sc.collection.children.link(rig)
    created = [checkered_cube(sc)] + [add_camera(sc, n, *v, rig) for n, v in CAMERAS.items()]
    sc.camera = created[1]
    sc.tessera_dataset.out_dir = str(tmp_path / "out")
    with bpy.context.temp_override(scene=sc, view_layer=sc.view_layers[0]):
        bpy.context.view_layer.update()
        yield sc
    for obj in created:
        bpy.data.objects.remove(obj)
    bpy.data.collections.remove(rig)
    bpy.data.scenes.remove(sc)


def operator(tessera):
    module = importlib.import_module(f"{tessera.__name__}.addon.operators.render_dataset")
    return Modal(module.TESSERA_OT_render_dataset)


def blender_pixels(scene, obj, points, w, h) -> np.ndarray:
    """Blender's own projection of ``points [N, 3]`` into ``obj``'s image, pixels [N, 2]."""
    ndc = [world_to_camera_view(scene, obj, Vector(p)) for p in points]
    return np.array([[v.x * w, (1 - v.y) * h] for v in ndc])


def cube_depth_at(camera, u: float, v: float) -> float:
    """Camera-space z of the cube's surface seen through pixel position (u, v) (ray-box slabs)."""
    d_cam = np.linalg.solve(camera.K, [u, v, 1.0])  # z = 1: the ray parameter is camera z
    d = camera.world_from_cam[:3, :3] @ d_cam
    o = camera.center
    with np.errstate(divide="ignore"):
        t0, t1 = (-0.5 - o) / d, (0.5 - o) / d
    return float(np.max(np.minimum(t0, t1)))


def test_renders_every_camera_into_a_scene_folder_core_reads(tessera, scene, tmp_path):
    out = tmp_path / "out"
    settings = (scene.camera, scene.cycles.samples, scene.view_layers[0].use_pass_z,
                scene.render.image_settings.file_format)
    op = operator(tessera)
    assert op.begin(bpy.context), op.reports
    assert not bpy.ops.tessera.render_dataset.poll(), "one run per scene"
    while (result := op.event("TIMER")) == {"PASS_THROUGH"}:
        pass
    assert result == {"FINISHED"}, op.reports
    assert op.reports[-1][0] == {"INFO"} and "3 cameras" in op.reports[-1][1]
    assert bpy.ops.tessera.render_dataset.poll()
    assert (scene.camera, scene.cycles.samples, scene.view_layers[0].use_pass_z,
            scene.render.image_settings.file_format) == settings, "the scene's settings are back"
    assert [p.name for p in tmp_path.iterdir()] == ["out"], "no temporary folder left"

    frames = {f.image_path.stem: f for f in read_transforms(out)}
    assert sorted(frames) == sorted(CAMERAS)
    assert sorted(p.name for p in (out / "images").iterdir()) == [f"{n}.png" for n in sorted(CAMERAS)]
    for name, frame in frames.items():
        cam, obj = frame.camera, bpy.data.objects[name]
        assert (cam.width, cam.height) == (32, 24)
        with Image.open(frame.image_path) as im:
            assert im.size == (32, 24)
        ours, z = cam.project(CUBE)
        assert (z > 0).all()
        np.testing.assert_allclose(ours, blender_pixels(scene, obj, CUBE, 32, 24), atol=0.01)
        depth = read_depth(out / "depth" / f"{name}.exr")
        assert depth.shape == (24, 32)
        (u, v), = cam.project(np.zeros((1, 3)))[0]  # the cube's centre: well inside its image
        i, j = int(v), int(u)
        expect = cube_depth_at(cam, j + 0.5, i + 0.5)
        assert depth[i, j] == pytest.approx(expect, rel=0.02), name
        assert depth[0, 0] == 0.0, "the sky has no depth"

    loaded = read_scene(out)
    assert len(loaded.frames) == 3 and loaded.sparse_dir == out / "sparse" / "0"
    assert len(loaded.points) > 0 and np.abs(loaded.points).max() <= 0.5 + 1e-6, "points on the cube"
    assert any("images: 3" in line for line in describe(out))


def test_collection_of_cameras_and_execute(tessera, scene, tmp_path):
    rig2 = bpy.data.collections.new("rig2")
    scene.collection.children.link(rig2)
    rig2.objects.link(bpy.data.objects["cam_c"])
    s = scene.tessera_dataset
    s.cameras, s.collection, s.depth = "COLLECTION", rig2, False
    s.use_scene_resolution, s.resolution_percentage = False, 25
    try:
        assert bpy.ops.tessera.render_dataset() == {"FINISHED"}  # no window: execute blocks
        assert bpy.ops.tessera.render_dataset() == {"FINISHED"}  # again: its own earlier output is replaced
    finally:
        bpy.data.collections.remove(rig2)
    (frame,) = read_transforms(tmp_path / "out")
    assert frame.image_path.stem == "cam_c" and (frame.camera.width, frame.camera.height) == (16, 12)
    assert not (tmp_path / "out" / "depth").exists()
    assert scene.render.resolution_percentage == 50


def test_no_cameras_is_an_error_and_creates_nothing(tessera, scene, tmp_path):
    for obj in list(scene.objects):
        if obj.type == "CAMERA":
            for coll in obj.users_collection:
                coll.objects.unlink(obj)
    with pytest.raises(RuntimeError, match="no cameras in scene 'dataset_test'"):
        bpy.ops.tessera.render_dataset()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("problem", ["orthographic", "output is a file", "not empty", "a user's dataset"])
def test_bad_camera_or_output_is_an_error_naming_it(tessera, scene, tmp_path, problem):
    out = tmp_path / "out"
    if problem == "orthographic":
        bpy.data.objects["cam_c"].data.type = "ORTHO"
        expect = "camera 'cam_c' is orthographic"
    elif problem == "output is a file":
        out.write_text("")
        expect = re.escape(f"{out}: the output is a file")
    elif problem == "not empty":
        out.mkdir()
        (out / "notes.txt").write_text("mine")
        expect = "not empty"
    else:  # a dataset the user made: it holds a transforms.json, but not Tessera's marker
        (out / "images").mkdir(parents=True)
        (out / "images" / "photo.png").write_bytes(b"the user's photo")
        (out / "transforms.json").write_text("{}")
        expect = "not empty"
    before = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    with pytest.raises(RuntimeError, match=expect):
        bpy.ops.tessera.render_dataset()
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == before


def test_escape_after_the_first_camera_leaves_nothing(tessera, scene, tmp_path):
    op = operator(tessera)
    camera = scene.camera
    assert op.begin(bpy.context), op.reports
    assert op.event("MOUSEMOVE") == {"PASS_THROUGH"}
    assert op.event("TIMER") == {"PASS_THROUGH"}
    (tmp,) = tmp_path.iterdir()
    assert tmp.name.startswith(".out.") and len(list((tmp / "images").iterdir())) == 1
    assert op.event("ESC") == {"CANCELLED"}
    assert op.reports[-1][0] == {"WARNING"} and "cancelled" in op.reports[-1][1]
    assert list(tmp_path.iterdir()) == [], "no output folder, no temporary folder"
    assert scene.camera == camera and bpy.ops.tessera.render_dataset.poll()
