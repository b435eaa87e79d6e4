"""datagen without Blender: meshes, categories, views, pairs, GPS, EXR, planning, manifest."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from core.cameras import rigid_inverse
from core.errors import TesseraError
from datagen import shapes
from datagen.categories import build_object, categories
from datagen.config import Layout, ObjectsConfig, SceneConfig
from datagen.exr import NONE, ZIP, ZIPS, read_exr, write_exr
from datagen.gps import GeoOrigin, exif_gps, latlonalt_from_local, local_from_latlonalt, read_exif_gps
from datagen.manifest import Manifest
from datagen.objects import build_content, plan
from datagen.pairs import band_views, kmeans, random_rigid, random_rotation, registration_json, split_blocks
from datagen.views import fibonacci_directions, heading_pitch_roll, look_at, object_cameras


def test_at_least_30_categories_build_valid_meshes_that_vary_with_the_seed():
    names = categories()
    assert len(names) >= 30
    for name in names:
        a, b = build_object(name, np.random.default_rng(1)), build_object(name, np.random.default_rng(2))
        for m in (a, b):
            assert np.isfinite(m.vertices).all() and m.faces.min() >= 0 and m.faces.max() < len(m.vertices)
            assert abs(m.vertices[:, 2].min()) < 1e-9, name  # stands on the ground
            assert shapes.face_areas(m).sum() > 0
        assert a.vertices.shape != b.vertices.shape or not np.allclose(a.vertices, b.vertices), name
        again = build_object(name, np.random.default_rng(1))
        np.testing.assert_array_equal(a.vertices, again.vertices)
        np.testing.assert_array_equal(a.faces, again.faces)


def test_unknown_category_is_a_user_error():
    with pytest.raises(TesseraError, match="unknown category 'teleporter'"):
        build_object("teleporter", np.random.default_rng(0))


def test_primitives_are_closed_where_they_should_be():
    # a closed surface has every edge shared by exactly two faces
    for mesh in (shapes.box((1, 2, 3)), shapes.cylinder(0.5, 1.0), shapes.torus(1.0, 0.2)):
        e = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, counts = np.unique(e, axis=0, return_counts=True)
        assert (counts == 2).all()
    np.testing.assert_allclose(shapes.face_areas(shapes.box((1, 2, 3))).sum(), 22.0)


def test_surface_samples_lie_on_the_surface(rng):
    pts, _ = shapes.surface_samples(shapes.box((2, 2, 2)), 500, rng)
    assert np.allclose(np.abs(pts).max(axis=1), 1.0)
    sphere = shapes.sphere(1.0, rings=40, segments=80)
    pts, _ = shapes.surface_samples(sphere, 500, rng)
    assert np.abs(np.linalg.norm(pts, axis=1) - 1).max() < 0.01


def test_look_at_and_heading_pitch_roll_look_where_asked():
    eye, target = np.array([3.0, -2.0, 1.5]), np.array([0.1, 0.2, 0.3])
    cam_from_world = look_at(eye, target)
    p = cam_from_world[:3, :3] @ target + cam_from_world[:3, 3]
    assert abs(p[0]) < 1e-12 and abs(p[1]) < 1e-12 and p[2] > 0
    # looking straight down with the image top towards +x (heading 0)
    down = heading_pitch_roll(np.array([0.0, 0.0, 10.0]), 0.0, math.pi / 2)
    world_from_cam = rigid_inverse(down)
    np.testing.assert_allclose(world_from_cam[:3, 2], [0, 0, -1], atol=1e-12)  # optical axis
    np.testing.assert_allclose(world_from_cam[:3, 1], [-1, 0, 0], atol=1e-12)  # image down = -x
    np.testing.assert_allclose(np.linalg.det(world_from_cam[:3, :3]), 1.0)


def test_fibonacci_views_are_spread_and_look_at_the_object(rng):
    d = fibonacci_directions(200, -0.3, rng, jitter=0.0)
    assert d[:, 2].min() >= -0.3 - 1e-9 and abs(d.mean(0)[:2]).max() < 0.05
    cams = object_cameras(np.array([0, 0, 1.0]), 1.0, 50, 64, 64, math.radians(45), (1.2, 1.8),
                          math.radians(-20), rng)
    uv, z = np.stack([c.project(np.array([[0, 0, 1.0]]))[0][0] for c in cams]), [c.center for c in cams]
    assert np.abs(uv - 32).max() < 8  # the object centre stays near the image centre
    dist = np.linalg.norm(np.array(z) - [0, 0, 1], axis=1)
    fit = 1.0 / math.sin(math.radians(22.5))
    assert dist.min() >= 1.2 * fit - 1e-9 and dist.max() <= 1.8 * fit + 1e-9


def test_kmeans_separates_two_clusters(rng):
    pts = np.concatenate([rng.normal(size=(30, 3)), rng.normal(size=(20, 3)) + 10])
    labels = kmeans(pts, 2, np.random.default_rng(3))
    assert len(set(labels[:30])) == 1 and len(set(labels[30:])) == 1 and labels[0] != labels[-1]


def test_random_rigid_respects_its_bounds(rng):
    for _ in range(50):
        T = random_rigid(rng, math.radians(10), 0.3)
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) > 0
        assert math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1))) <= 10 + 1e-9
        assert np.linalg.norm(T[:3, 3]) <= 0.3
    traces = np.array([np.trace(random_rotation(rng, math.pi)) for _ in range(300)])
    angles = np.arccos(np.clip((traces - 1) / 2, -1, 1))
    assert max(angles) > math.radians(150)  # unrestricted really reaches large turns


def test_blocks_map_back_to_the_world(rng):
    cams = object_cameras(np.zeros(3), 1.0, 12, 32, 32, 1.0, (1.2, 1.5), 0.0, rng)
    blocks = split_blocks(np.array([c.center for c in cams]), rng, math.pi, 1.0)
    assert sorted(blocks[0].views + blocks[1].views) == list(range(12))
    for b in blocks:
        for i in b.views:
            in_block = b.cam_from_block(cams[i].cam_from_world)
            np.testing.assert_allclose(in_block @ rigid_inverse(b.target_from_source), cams[i].cam_from_world,
                                       atol=1e-12)
    gt = registration_json(blocks, [f"{i:04d}" for i in range(12)])
    b01 = np.array(gt["block0_from_block1"])
    np.testing.assert_allclose(blocks[0].target_from_source @ b01, blocks[1].target_from_source, atol=1e-12)


def test_a_partial_pair_leaves_out_the_views_near_the_plane_between_its_blocks(rng):
    cams = object_cameras(np.zeros(3), 1.0, 200, 32, 32, 1.0, (1.2, 1.5), -math.pi / 2, rng)
    centers = np.array([c.center for c in cams])
    labels = kmeans(centers, 2, np.random.default_rng(3))
    band = band_views(centers, labels, math.radians(60), np.zeros(3))
    # brute force: elevation above the plane through the origin perpendicular to the
    # difference of the two blocks' mean viewing directions
    d = centers / np.linalg.norm(centers, axis=1, keepdims=True)
    axis = d[labels == 1].mean(0) - d[labels == 0].mean(0)
    elevation = np.degrees(np.arcsin(d @ axis / np.linalg.norm(axis)))
    np.testing.assert_array_equal(band, np.abs(elevation) < 30)
    assert 0.4 < band.mean() < 0.6  # a band of +-30 deg holds sin(30 deg) of a sphere
    # split_blocks: the same 2-means labels and perturbations; only views are taken out
    full = split_blocks(centers, np.random.default_rng(3), math.pi, 1.0)
    part = split_blocks(centers, np.random.default_rng(3), math.pi, 1.0, math.radians(90), np.zeros(3))
    for f, p in zip(full, part):
        np.testing.assert_array_equal(f.target_from_source, p.target_from_source)
        assert set(p.views) < set(f.views)
    kept = np.zeros(len(cams), bool)
    kept[part[0].views + part[1].views] = True
    assert np.abs(elevation[kept]).min() > np.abs(elevation[~kept]).max()


def test_the_band_of_a_ring_split_by_x_is_about_the_yz_plane():
    """Views on a horizontal ring, split by the sign of x: by symmetry the blocks' axis is
    x, so a 60 deg band holds the views within 30 deg of the y axis, whatever the radius."""
    theta = np.radians(np.arange(0, 360, 7.5) + 1.0)
    radius = np.where(np.arange(len(theta)) % 2, 2.0, 3.0)[:, None]
    centers = radius * np.c_[np.cos(theta), np.sin(theta), np.zeros_like(theta)] + [0.5, -1.0, 2.0]
    labels = (centers[:, 0] > 0.5).astype(np.int64)
    band = band_views(centers, labels, math.radians(60), np.array([0.5, -1.0, 2.0]))
    from_y = np.degrees(np.abs(np.arcsin(np.cos(theta))))  # angle to the yz plane
    np.testing.assert_array_equal(band, from_y < 30)
    assert band.sum() == 16


def test_a_partial_pair_renders_only_the_views_its_blocks_use(rng):
    from datagen.objects import without_unused_views

    cams = object_cameras(np.zeros(3), 1.0, 12, 32, 32, 1.0, (1.2, 1.5), 0.0, rng)
    blocks = split_blocks(np.array([c.center for c in cams]), rng, math.pi, 1.0)
    blocks[0].views, blocks[1].views = blocks[0].views[1:], blocks[1].views[:-1]
    kept, renumbered = without_unused_views(cams, blocks)
    assert len(kept) == 10
    for old, new in zip(blocks, renumbered):
        assert [kept[i] for i in new.views] == [cams[i] for i in old.views]
        assert new.target_from_source is old.target_from_source


def test_seen_points_are_in_front_of_the_rendered_surface():
    from core.cameras import Camera, intrinsics
    from datagen.objects import seen_in

    cam = Camera(40, 30, intrinsics(50.0, 50.0, 20.0, 15.0), np.eye(4))  # at the origin, looking along +z
    depth = np.zeros((30, 40), np.float32)
    depth[:, :20] = 2.0  # a wall at z = 2 over the left half of the image, nothing on the right
    points = np.array([[-0.2, 0.0, 1.5],  # in front of the wall
                       [-0.2, 0.1, 2.0],  # on it
                       [-0.2, 0.0, 2.3],  # behind it
                       [0.2, 0.0, 2.0],  # where the render has no surface
                       [-5.0, 0.0, 2.0],  # outside the image
                       [0.0, 0.0, -1.0]])  # behind the camera
    np.testing.assert_array_equal(seen_in(points, [cam, cam], [depth, depth]), [2, 2, 0, 0, 0, 0])
    np.testing.assert_array_equal(seen_in(points, [cam], [depth]), [1, 1, 0, 0, 0, 0])
    # the margin: 1 % of the depth plus two pixels' footprint (2 * 2.0 / 50) = 0.1 at z = 2
    near = np.array([[-0.2, 0.0, 2.05], [-0.2, 0.0, 2.15]])
    np.testing.assert_array_equal(seen_in(near, [cam], [depth]), [1, 0])
    # the same scene with camera and points moved together: the pose is used as cam_from_world
    from core.register.rigid import apply, make_transform
    from core.gaussians import rotation_from_quat

    world_from_cam = make_transform(rotation_from_quat([0.3, -0.5, 0.8, 0.1]), [1.0, -2.0, 0.5])
    moved = Camera(40, 30, cam.K, rigid_inverse(world_from_cam))
    np.testing.assert_array_equal(seen_in(apply(world_from_cam, np.r_[points, near]), [moved], [depth]),
                                  [1, 1, 0, 0, 0, 0, 1, 0])


def test_gps_round_trip_and_exif(tmp_path, rng):
    origin = GeoOrigin(47.3769, 8.5417, 408.0)
    local = rng.uniform(-500, 500, size=(20, 3))
    lla = latlonalt_from_local(local, origin)
    np.testing.assert_allclose(local_from_latlonalt(lla, origin), local, atol=1e-9)
    # 1 m north is about 1 / 111 km of latitude
    assert abs(latlonalt_from_local(np.array([[0, 1.0, 0]]), origin)[0, 0] - origin.lat - 1 / 111_200) < 1e-7
    from PIL import Image

    lat, lon, alt = lla[0]
    Image.new("RGB", (8, 8)).save(tmp_path / "a.jpg", exif=exif_gps(lat, lon, alt, 3.0))
    back = read_exif_gps(tmp_path / "a.jpg")
    np.testing.assert_allclose(back[:2], (lat, lon), atol=1e-7)
    assert abs(back[2] - alt) < 1e-3
    south = exif_gps(-33.9, -151.2, -5.0)
    Image.new("RGB", (8, 8)).save(tmp_path / "b.jpg", exif=south)
    np.testing.assert_allclose(read_exif_gps(tmp_path / "b.jpg"), (-33.9, -151.2, -5.0), atol=1e-6)


@pytest.mark.parametrize("compression", [NONE, ZIPS, ZIP])
def test_exr_matches_the_openexr_package(tmp_path, rng, compression):
    OpenEXR = pytest.importorskip("OpenEXR")
    channels = {"Z": rng.random((37, 21)).astype(np.float32) * 30, "A": np.zeros((37, 21), np.float32)}
    write_exr(tmp_path / "ours.exr", channels, compression)
    with OpenEXR.File(str(tmp_path / "ours.exr"), separate_channels=True) as f:
        for k, v in channels.items():
            np.testing.assert_array_equal(f.channels()[k].pixels, v)
    codes = {NONE: OpenEXR.NO_COMPRESSION, ZIPS: OpenEXR.ZIPS_COMPRESSION, ZIP: OpenEXR.ZIP_COMPRESSION}
    theirs = {"Z": channels["Z"], "half": channels["Z"].astype(np.float16)}
    header = {"compression": codes[compression], "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, dict(theirs)) as f:  # (the package rewrites the dict it is given)
        f.write(str(tmp_path / "theirs.exr"))
    back = read_exr(tmp_path / "theirs.exr")
    np.testing.assert_array_equal(back["Z"], theirs["Z"])
    np.testing.assert_array_equal(back["half"], theirs["half"])


def test_plan_is_deterministic_and_splits_follow_the_seed(tmp_path):
    cfg = ObjectsConfig(out=tmp_path, count=200, seed=5)
    a, b = plan(cfg), plan(cfg)
    assert a == b
    assert {it.category for it in a} == set(categories())
    fractions = {s: sum(it.split == s for it in a) / len(a) for s in ("train", "val", "test")}
    assert 0.7 < fractions["train"] < 0.9
    assert 0.03 < fractions["val"] < 0.18 and 0.03 < fractions["test"] < 0.18
    other = plan(dataclasses.replace(cfg, seed=6))
    assert [it.seed for it in other] != [it.seed for it in a]
    given = plan(dataclasses.replace(cfg, count=5, categories="mug, vase"))
    assert [it.name for it in given] == ["00000_mug", "00001_vase", "00002_mug", "00003_vase", "00004_mug"]
    from datagen.categories import held_out_categories

    held = set(held_out_categories())
    training = plan(dataclasses.replace(cfg, exclude_held_out=True))
    assert {it.category for it in training} == set(categories()) - held
    named = plan(dataclasses.replace(cfg, count=4, exclude_held_out=True, categories=f"mug,{sorted(held)[0]}"))
    assert {it.category for it in named} == {"mug"}
    with pytest.raises(TesseraError, match="held out"):
        plan(dataclasses.replace(cfg, exclude_held_out=True, categories=sorted(held)[0]))


def test_content_is_deterministic_and_views_do_not_change_the_mesh(tmp_path):
    cfg = ObjectsConfig(out=tmp_path, count=1, views=6, points=100, categories="lamp")
    item = plan(cfg)[0]
    a, b = build_content(cfg, item), build_content(cfg, item)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.points, b.points)
    for ca, cb in zip(a.cameras, b.cameras):
        np.testing.assert_array_equal(ca.cam_from_world, cb.cam_from_world)
    more = build_content(dataclasses.replace(cfg, views=9), item)
    np.testing.assert_array_equal(a.mesh.vertices, more.mesh.vertices)


def test_scene_plan_is_deterministic_with_priors_near_the_truth(tmp_path):
    from datagen.scene import plan as plan_scene
    from datagen.scene import town_of

    for layout in Layout:
        cfg = SceneConfig(out=tmp_path, layout=layout, images=60, gps_sigma=2.0, rotation_sigma_deg=1.0)
        town = town_of(cfg)
        a, b = plan_scene(cfg, town), plan_scene(cfg, town_of(cfg))
        np.testing.assert_array_equal(town.mesh.vertices, town_of(cfg).mesh.vertices)
        errors = np.array([im.prior_position - im.camera.center for im in a])
        assert 0.5 < errors[:, :2].std() < 4.0 and np.abs(errors).max() < 6 * 3.0
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x.camera.cam_from_world, y.camera.cam_from_world)
            np.testing.assert_array_equal(x.prior_position, y.prior_position)
        R = a[0].prior_rotation @ a[0].camera.cam_from_world[:3, :3].T
        assert 0 < math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 6
        heights = np.array([im.camera.center[2] for im in a])
        expected = cfg.altitude if layout == Layout.AERIAL else 1.7
        assert np.abs(heights - expected).max() < 5


def test_manifest_refuses_other_settings_and_unusable_folders(tmp_path):
    cfg = {"seed": 1, "views": 4, "count": 2}
    m = Manifest.open(tmp_path / "c", "objects", cfg)
    m.add("a", index=0)
    m.record("a", None, 1.0)
    m.save()
    again = Manifest.open(tmp_path / "c", "objects", {**cfg, "count": 9})  # count may change
    assert again.items["a"]["status"] == "done"
    with pytest.raises(TesseraError, match="other settings \\(views\\)"):
        Manifest.open(tmp_path / "c", "objects", {**cfg, "views": 5})
    with pytest.raises(TesseraError, match="scene"):
        Manifest.open(tmp_path / "c", "scene", cfg)
    # an option added later reads as its old behaviour in a manifest made before it
    Manifest.open(tmp_path / "c", "objects", {**cfg, "exclude_held_out": False})
    with pytest.raises(TesseraError, match="other settings \\(exclude_held_out\\)"):
        Manifest.open(tmp_path / "c", "objects", {**cfg, "exclude_held_out": True})
    later = {**cfg, "exclude_held_out": False, "max_block_gap_deg": 0.0, "seen_points": False}
    Manifest.open(tmp_path / "c", "objects", later)  # a folder made before the options: made without them
    with pytest.raises(TesseraError, match="other settings \\(max_block_gap_deg, seen_points\\)"):
        Manifest.open(tmp_path / "c", "objects", {**later, "max_block_gap_deg": 60.0, "seen_points": True})
    (tmp_path / "file").write_text("x")
    with pytest.raises(TesseraError, match="cannot create the output folder") as e:
        Manifest.open(tmp_path / "file" / "sub", "objects", cfg)
    assert str(tmp_path / "file" / "sub") in str(e.value)
    assert json.loads((tmp_path / "c" / "manifest.json").read_text())["counts"]["done"] == 1


def test_cli_is_generated_from_the_configs():
    from datagen.cli import build_parser

    args = build_parser().parse_args(["scene", "--out", "x", "--layout", "street", "--gps-sigma", "2.5",
                                      "--no-denoise"])
    assert args.layout == Layout.STREET and args.gps_sigma == 2.5 and args.denoise is False
    assert args.out == Path("x") and args.gps_sigma_z is None
    args = build_parser().parse_args(["objects", "--out", "y", "--categories", "mug,vase", "--workers", "2"])
    assert args.categories == "mug,vase" and args.workers == 2 and args.views == 120


def test_a_band_that_leaves_a_block_without_views_is_refused_naming_the_object(tmp_path):
    from datagen.runner import guarded

    # 3 views split 2 + 1: any band, however narrow, leaves a block under 2 views; so do seen points
    for options in (dict(max_block_gap_deg=1.0), dict(seen_points=True)):
        cfg = ObjectsConfig(out=tmp_path, count=1, views=3, points=100, categories="lamp", **options)
        item = plan(cfg)[0]
        error = guarded(item.name, build_content, cfg, item).error
        assert error.startswith(f"{item.name}: a block keeps ") and error.count(item.name) == 1, error
    cfg = ObjectsConfig(out=tmp_path, count=1, views=6, points=100, categories="lamp")
    assert len(build_content(cfg, plan(cfg)[0]).cameras) == 6  # no band, no seen points: as before
    partial = build_content(dataclasses.replace(cfg, views=200, max_block_gap_deg=60), item)
    assert len(partial.cameras) < 200 and sorted(partial.blocks[0].views + partial.blocks[1].views) == list(
        range(len(partial.cameras)))


def test_seen_points_are_what_each_block_writes_in_its_own_frame(tmp_path):
    """``write_ground_truth`` with seen points (no Blender: depth maps written by hand, so
    that only each block's first two views see, and only on the right half): each block's
    model holds exactly the samples ``seen_in`` counts in two of its views, moved into the
    block's frame, with their colours."""
    from core.io.colmap import read_colmap
    from datagen.objects import seen_in, write_ground_truth
    from datagen.outputs import write_depth

    cfg = ObjectsConfig(out=tmp_path, count=1, views=10, points=300, resolution=32, categories="lamp",
                        seen_points=True)
    content = build_content(cfg, plan(cfg)[0])
    (tmp_path / "depth").mkdir()
    firsts = {b.views[0] for b in content.blocks} | {b.views[1] for b in content.blocks}
    depths = []
    for i, name in enumerate(content.view_names):
        depth = np.full((32, 32), 1e-3, np.float32)  # a surface in front of everything: nothing seen
        if i in firsts:  # but each block's first two views see the right half of their image
            depth[:, 16:], depth[:, :16] = 1e3, 0.0
        write_depth(tmp_path / "depth" / f"{name}.exr", depth)
        depths.append(depth)
    write_ground_truth(tmp_path, content, seen_points=True)
    for b, block in enumerate(content.blocks):
        seen = seen_in(content.points, [content.cameras[i] for i in block.views], [depths[i] for i in block.views]) >= 2
        assert 0 < seen.sum() < len(seen)
        model = read_colmap(tmp_path / "blocks" / f"block_{b}" / "sparse" / "0")
        expected = content.points[seen] @ block.block_from_world[:3, :3].T + block.block_from_world[:3, 3]
        np.testing.assert_allclose(model.points, expected, atol=1e-9)
        np.testing.assert_array_equal(model.colors, content.colors[seen])
