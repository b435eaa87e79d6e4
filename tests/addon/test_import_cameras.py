"""Import Cameras: Render Dataset → Import Cameras reproduces every camera's K and pose (from
transforms.json and from the COLMAP model) and the point count; a malformed file is one
error naming it, and the scene is unchanged."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import bpy
from core.io.colmap_points import read_points3d
from tests.addon.test_render_dataset import CAMERAS, operator, scene  # noqa: F401  (the fixture)


def render_dataset(tessera, out):
    op = operator(tessera)
    assert op.begin(bpy.context), op.reports
    while (result := op.event("TIMER")) == {"PASS_THROUGH"}:
        pass
    assert result == {"FINISHED"}, op.reports


def state():
    r = bpy.context.scene.render
    return (sorted(o.name for o in bpy.data.objects), sorted(c.name for c in bpy.data.collections),
            r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x, r.pixel_aspect_y)


@pytest.fixture
def dataset(tessera, scene, tmp_path):  # noqa: F811
    dataset_mod = importlib.import_module(f"{tessera.__name__}.addon.dataset")
    out = tmp_path / "out"
    truth = {n: dataset_mod.camera_of(scene, bpy.data.objects[n]) for n in CAMERAS}
    render_dataset(tessera, out)
    yield out, truth, dataset_mod
    for coll in [c for c in bpy.data.collections if c.name.startswith("Tessera ")]:
        for o in list(coll.objects):
            bpy.data.objects.remove(o)
        bpy.data.collections.remove(coll)


@pytest.mark.parametrize("source", ["transforms.json", "sparse/0/cameras.txt", "."])
def test_round_trip_is_exact(dataset, scene, source, capsys):  # noqa: F811
    out, truth, dataset_mod = dataset
    before = set(bpy.data.objects.keys())
    assert bpy.ops.tessera.import_cameras(filepath=str(out / source)) == {"FINISHED"}
    new = [bpy.data.objects[n] for n in set(bpy.data.objects.keys()) - before]
    cams = {o.name.split(".")[0]: o for o in new if o.type == "CAMERA"}
    assert sorted(cams) == sorted(CAMERAS)
    for name, obj in cams.items():
        got, want = dataset_mod.camera_of(scene, obj), truth[name]
        assert (got.width, got.height) == (want.width, want.height)
        np.testing.assert_allclose(got.K, want.K, atol=1e-6, rtol=0)
        np.testing.assert_allclose(got.cam_from_world, want.cam_from_world, atol=1e-6, rtol=0)
        assert obj.data.background_images[0].image.filepath.endswith(f"{name}.png")
    (points,) = [o for o in new if o.type == "MESH"]
    assert len(points.data.vertices) == len(read_points3d(out / "sparse" / "0")[0]) > 0
    assert f"imported 3 cameras and {len(points.data.vertices)} points" in capsys.readouterr().out


def _broken_json(out):
    (out / "transforms.json").write_text('{"frames": [')
    return out / "transforms.json", "invalid JSON"


def _bad_matrix(out):
    import json

    meta = json.loads((out / "transforms.json").read_text())
    meta["frames"][1]["transform_matrix"] = [[1, 0], [0, 1]]
    (out / "transforms.json").write_text(json.dumps(meta))
    return out / "transforms.json", "expected 4x4"


def _truncated_colmap(out):
    p = out / "sparse" / "0" / "images.txt"
    p.write_text("\n".join(p.read_text().splitlines()[:-2]).replace(" 1 cam", " 1"))  # a line cut short
    return p.parent, "truncated or corrupt"


def _unknown_camera_model(out):
    p = out / "sparse" / "0" / "cameras.txt"
    lines = [ln.split() for ln in p.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    p.write_text("\n".join(" ".join([f[0], "EQUIRECTANGULAR", *f[2:]]) for f in lines))
    return p, "not supported"


@pytest.mark.parametrize("breaks", [_broken_json, _bad_matrix, _truncated_colmap, _unknown_camera_model])
def test_malformed_input_is_one_error_and_changes_nothing(dataset, breaks):
    out, _, _ = dataset
    path, message = breaks(out)
    before = state()
    with pytest.raises(RuntimeError, match=message) as e:
        bpy.ops.tessera.import_cameras(filepath=str(path))
    text = str(e.value).strip()
    assert str(path) in text  # the file, or a file inside the folder given
    assert "Traceback" not in text and len(text.splitlines()) == 1
    assert state() == before
