"""datagen with Blender: tiny corpora and towns rendered for real (64x64, 4 views, 4 samples)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")

from PIL import Image

from core.cameras import rigid_inverse
from core.io.colmap import read_colmap
from core.io.transforms import read_transforms
from datagen import objects, scene
from datagen.config import ImageFormat, Layout, ObjectsConfig, SceneConfig, config_json
from datagen.gps import GeoOrigin, local_from_latlonalt, read_exif_gps
from datagen.manifest import Manifest
from datagen.outputs import read_depth

pytestmark = pytest.mark.blender

# vase and mug: smooth, many vertices; nosuch: unknown; chair: its folder is blocked by a file
CATEGORIES = "vase,mug,nosuch,chair"


def tiny_objects(out: Path) -> ObjectsConfig:
    return ObjectsConfig(out=out, count=4, views=4, resolution=64, samples=4, denoise=False, seed=3,
                         categories=CATEGORIES, points=400, max_rotation_deg=180.0)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    cfg = tiny_objects(tmp_path_factory.mktemp("corpus"))
    Manifest.open(cfg.out, "objects", config_json(cfg))  # datagen's own folder (it refuses others) ...
    blocked = cfg.out / "objects" / "00003_chair"  # ... with a file in an item's place
    blocked.parent.mkdir(parents=True)
    blocked.write_text("not a folder")  # an unwritable output path for one item
    code = objects.main(cfg, progress=False)
    return cfg, code


def _view(item: Path, frame):
    stem = frame.image_path.stem
    mask = np.array(Image.open(item / "masks" / f"{stem}.png")) > 0
    return mask, read_depth(item / "depth" / f"{stem}.exr")


def _window(a: np.ndarray, i: np.ndarray, j: np.ndarray, fill: float) -> np.ndarray:
    """The 3x3 neighbourhoods ``[N, 9]`` of pixels (i, j) of ``a``, padded with ``fill``."""
    p = np.pad(a.astype(np.float64), 1, constant_values=fill)
    return np.stack([p[i + 1 + di, j + 1 + dj] for di in (-1, 0, 1) for dj in (-1, 0, 1)], -1)


def visible(camera, vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
            normals: np.ndarray | None = None) -> np.ndarray:
    """Which ``points [N, 3]`` on the mesh the camera sees, by ray casting (independent of the
    renderer); with ``normals [N, 3]``, only points not seen at a grazing angle."""
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree

    tree = BVHTree.FromPolygons(vertices.tolist(), faces.tolist())
    centre = camera.center
    rays = points - centre
    dist = np.linalg.norm(rays, axis=1)
    rays /= dist[:, None]
    out = np.zeros(len(points), dtype=bool)
    for k in range(len(points)):
        hit = tree.ray_cast(Vector(centre.tolist()), Vector(rays[k].tolist()), dist[k] * 1.01)
        out[k] = hit[0] is not None and hit[3] >= dist[k] * (1 - 1e-4)
    if normals is not None:
        out &= np.abs((rays * normals).sum(1)) > 0.3
    return out


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals ``[V, 3]``."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], np.cross(b - a, c - a))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def depth_errors(camera, depth: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative error ``[N]`` of the rendered depth against each point's camera z, and the point's
    ray length over its z ``[N]``, for the ``points [N, 3]`` that project into the image.

    Depth is sampled once per pixel somewhere inside it, so a point is matched by the
    closest value in its 3x3 neighbourhood.
    """
    h, w = depth.shape
    uv, z = camera.project(points)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h) & (z > 0)
    j, i = np.floor(uv[ok]).astype(int).T
    near = _window(np.where(depth > 0, depth, np.inf), i, j, np.inf)
    err = np.abs(near - z[ok][:, None]).min(1) / z[ok]
    return err, np.linalg.norm(points[ok] - camera.center, axis=1) / z[ok]


def assert_depth_is_camera_z(camera, depth, points: np.ndarray, fraction: float) -> None:
    """Most ``points`` match the rendered depth within 2 % (a 64-pixel-wide view spans 1.3 % of
    the depth per pixel, and each pixel's depth comes from one jittered sample)."""
    err, ray_over_z = depth_errors(camera, depth, points)
    assert len(err) > 20
    assert np.mean(err < 0.02) > fraction
    off_axis = ray_over_z > 1.04  # where ray length and z differ by twice the tolerance
    if off_axis.sum() > 10:
        assert np.mean(err[off_axis] < 0.02) > fraction - 0.05  # z, not the distance along the ray


@pytest.mark.parametrize("name", ["00000_vase", "00001_mug"])
def test_vertices_project_into_the_mask_at_the_rendered_depth(corpus, name):
    cfg, _ = corpus
    item = cfg.out / "objects" / name
    mesh = np.load(item / "mesh.npz")
    vertices = mesh["vertices"]
    normals = vertex_normals(vertices, mesh["faces"])
    frames = read_transforms(item / "transforms.json")
    assert len(frames) == cfg.views
    for frame in frames:
        mask, depth = _view(item, frame)
        assert depth.shape == mask.shape == (64, 64) and mask.mean() > 0.02
        uv, z = frame.camera.project(vertices)
        ok = (uv >= 1).all(1) & (uv < 63).all(1) & (z > 0)
        assert ok.mean() > 0.9  # the object is in view
        j, i = np.floor(uv[ok]).astype(int).T
        in_mask = _window(mask, i, j, 0).max(1) > 0  # within a pixel of the silhouette
        assert in_mask.mean() > 0.99, frame.name
        seen = visible(frame.camera, vertices, mesh["faces"], vertices, normals)
        assert seen.mean() > 0.1
        assert_depth_is_camera_z(frame.camera, depth, vertices[seen], 0.97)


def test_colmap_model_and_transforms_hold_the_same_cameras(corpus):
    cfg, _ = corpus
    item = cfg.out / "objects" / "00000_vase"
    frames = {f.name: f.camera for f in read_transforms(item / "transforms.json")}
    model = read_colmap(item / "sparse" / "0", item / "images")
    assert sorted(f.name for f in model.frames) == sorted(frames)
    for f in model.frames:
        np.testing.assert_allclose(f.camera.K, frames[f.name].K, atol=1e-9)
        np.testing.assert_allclose(f.camera.cam_from_world, frames[f.name].cam_from_world, atol=1e-9)
    assert model.points.shape == (cfg.points, 3)
    mesh = np.load(item / "mesh.npz")["vertices"]
    assert (model.points >= mesh.min(0) - 1e-6).all() and (model.points <= mesh.max(0) + 1e-6).all()
    rgba = np.array(Image.open(item / "images" / "0000.png"))
    assert rgba.shape == (64, 64, 4) and rgba[0, 0, 3] == 0  # transparent background
    assert rgba[..., :3][rgba[..., 3] > 250].std() > 5  # textured, not a flat colour


def test_target_from_source_returns_blocks_to_the_world(corpus):
    cfg, _ = corpus
    item = cfg.out / "objects" / "00001_mug"
    truth = json.loads((item / "registration.json").read_text())
    world = {f.name: f.camera.cam_from_world for f in read_transforms(item / "transforms.json")}
    model = read_colmap(item / "sparse" / "0", item / "images")
    seen = []
    for b, block in enumerate(truth["blocks"]):
        T = np.array(block["target_from_source"])  # world_from_block
        assert not np.allclose(T, np.eye(4))
        frames = read_transforms(item / "blocks" / f"block_{b}" / "transforms.json")
        assert sorted(f.image_path.stem for f in frames) == sorted(block["views"])
        for f in frames:
            np.testing.assert_allclose(f.camera.cam_from_world @ rigid_inverse(T), world[f.name], atol=1e-9)
            seen.append(f.name)
        points = read_colmap(item / "blocks" / f"block_{b}" / "sparse" / "0").points
        np.testing.assert_allclose(points @ T[:3, :3].T + T[:3, 3], model.points, atol=1e-6)
    assert sorted(seen) == sorted(world)
    assert "maps points of the block's perturbed frame" in truth["meaning"]


def test_same_seed_same_cameras_and_meshes(corpus, tmp_path):
    cfg, _ = corpus
    for item in objects.plan(cfg)[:2]:
        again = objects.build_content(dataclasses.replace(cfg, out=tmp_path), item)
        folder = cfg.out / "objects" / item.name
        saved = np.load(folder / "mesh.npz")
        np.testing.assert_array_equal(saved["vertices"], again.mesh.vertices)
        np.testing.assert_array_equal(saved["faces"], again.mesh.faces)
        for f, cam in zip(read_transforms(folder / "transforms.json"), again.cameras):
            np.testing.assert_allclose(f.camera.cam_from_world, cam.cam_from_world, atol=1e-12)
            np.testing.assert_allclose(f.camera.K, cam.K, atol=1e-12)


def test_unknown_category_and_unwritable_item_fail_alone(corpus):
    cfg, code = corpus
    assert code == 1
    manifest = json.loads((cfg.out / "manifest.json").read_text())
    errors = {f["item"]: f["error"] for f in manifest["failures"]}
    assert set(errors) == {"00002_nosuch", "00003_chair"}
    assert errors["00002_nosuch"].startswith("00002_nosuch: unknown category 'nosuch'")
    assert errors["00003_chair"].startswith("00003_chair: cannot write")
    assert str(cfg.out / "objects" / "00003_chair") in errors["00003_chair"]
    assert manifest["items"]["00000_vase"]["status"] == "done" and manifest["counts"]["done"] == 2
    assert manifest["items"]["00001_mug"]["split"] in manifest["splits"]
    assert all(it["seed"] == objects.item_seed(cfg.seed, it["index"]) for it in manifest["items"].values())
    assert not list((cfg.out / "objects").glob(".*"))  # no temporary folders left behind


def test_rerun_skips_finished_items(corpus, monkeypatch):
    cfg, _ = corpus
    stamp = (cfg.out / "objects" / "00000_vase" / "item.json").stat().st_mtime_ns
    attempted = []
    real = objects.render_object

    def spy(c, item, threads):
        attempted.append(item.name)
        return real(c, item, threads)

    monkeypatch.setattr(objects, "render_object", spy)
    assert objects.main(dataclasses.replace(cfg, workers=1), progress=False) == 1
    assert sorted(attempted) == ["00002_nosuch", "00003_chair"]
    assert (cfg.out / "objects" / "00000_vase" / "item.json").stat().st_mtime_ns == stamp


def test_a_failing_render_names_the_item_and_the_batch_goes_on(tmp_path, monkeypatch):
    from datagen import blender

    real = blender.render

    def flaky(scene_, color_path, passes_path, alpha):
        if "00000_bowl" in str(color_path.parent.parent):
            raise RuntimeError("Cycles gave up")
        return real(scene_, color_path, passes_path, alpha)

    monkeypatch.setattr(blender, "render", flaky)
    cfg = ObjectsConfig(out=tmp_path / "flaky", count=2, views=2, resolution=32, samples=2, denoise=False,
                        categories="bowl,stool", points=50)
    assert objects.main(cfg, progress=False) == 1
    manifest = json.loads((cfg.out / "manifest.json").read_text())
    message = "00000_bowl: RuntimeError: view 0000: render failed: Cycles gave up"
    assert manifest["failures"] == [{"item": "00000_bowl", "error": message}]
    assert manifest["items"]["00001_stool"]["status"] == "done"
    assert not (cfg.out / "objects" / "00000_bowl").exists()


def test_scene_aerial_priors_exif_and_depth(tmp_path):
    cfg = SceneConfig(out=tmp_path / "town", layout=Layout.AERIAL, images=3, resolution=64, samples=4,
                      denoise=False, blocks=1, altitude=30.0, gps_sigma=2.0, rotation_sigma_deg=2.0,
                      points=3000)
    assert scene.main(cfg, progress=False) == 0
    frames = read_transforms(cfg.out / "transforms.json")
    priors = json.loads((cfg.out / "priors.json").read_text())
    assert len(frames) == len(priors["frames"]) == 3
    origin = GeoOrigin(cfg.origin_lat, cfg.origin_lon, cfg.origin_alt)
    model = read_colmap(cfg.out / "sparse" / "0", cfg.out / "images")
    town = np.load(cfg.out / "town.npz")
    for frame, prior in zip(frames, priors["frames"]):
        assert frame.image_path.suffix == ".jpg" and (cfg.out / prior["file_path"]) == frame.image_path
        offset = np.array(prior["position"]) - frame.camera.center
        assert 0 < np.linalg.norm(offset) < 6 * 3.0  # noisy, but a prior
        lla = read_exif_gps(frame.image_path)
        back = local_from_latlonalt(np.array([lla]), origin)[0]
        np.testing.assert_allclose(back, prior["position"], atol=0.01)
        assert np.array(prior["rotation_cam_from_world"]).shape == (3, 3)
        depth = read_depth(cfg.out / "depth" / f"{frame.image_path.stem}.exr")
        assert depth.shape == (48, 64) and (depth > 0).all()  # the ground fills every aerial view
        seen = visible(frame.camera, town["vertices"], town["faces"], model.points)
        assert_depth_is_camera_z(frame.camera, depth, model.points[seen], 0.95)


def test_scene_street_in_two_workers_resumes(tmp_path):
    cfg = SceneConfig(out=tmp_path / "street", layout=Layout.STREET, images=4, resolution=64, samples=4,
                      denoise=False, blocks=1, workers=2, image_format=ImageFormat.PNG, points=500)
    assert scene.main(cfg, progress=False) == 0
    manifest = json.loads((cfg.out / "manifest.json").read_text())
    assert manifest["counts"] == {"done": 4, "failed": 0, "pending": 0}
    frames = read_transforms(cfg.out / "transforms.json")
    assert [f.image_path.name for f in frames] == [f"{i:05d}.png" for i in range(4)]
    assert all(abs(f.camera.center[2] - 1.7) < 0.5 for f in frames)
    (cfg.out / "images" / "00002.png").unlink()
    stamp = (cfg.out / "images" / "00001.png").stat().st_mtime_ns
    assert scene.main(dataclasses.replace(cfg, workers=1), progress=False) == 0
    assert (cfg.out / "images" / "00002.png").is_file()
    assert (cfg.out / "images" / "00001.png").stat().st_mtime_ns == stamp


def test_render_script_runs_the_cli(tmp_path, root):
    out = tmp_path / "script"
    cmd = [sys.executable, str(root / "datagen" / "render.py"), "--", "objects", "--out", str(out),
           "--count", "1", "--views", "1", "--resolution", "16", "--samples", "1", "--no-denoise",
           "--categories", "bowl"]
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (out / "objects" / "00000_bowl" / "item.json").is_file()
    bad = subprocess.run(cmd[:3] + ["objects", "--out", str(out / "manifest.json" / "x")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120, check=False)
    assert bad.returncode == 2
    assert "cannot create the output folder" in bad.stderr and "manifest.json" in bad.stderr
