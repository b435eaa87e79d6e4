"""Registration end to end: a field moved and registered back, partial overlap, scale, the
command line, and what bad input gives."""

import json

import numpy as np
import pytest

from core.cameras import Camera, intrinsics
from core.cli import main
from core.gaussians import Gaussians
from core.io.ply import read_ply, write_ply
from core.register.field import CleanConfig, clean, load_field, surface_points
from core.register.merge import merge
from core.register.pipeline import Method, RegisterConfig, RegistrationFailed, register
from core.register.rigid import make_transform, rotation_error_deg
from core.gaussians import rotation_from_quat
from tests.helpers.fields import cut, output_folder, surface_field
from tests.helpers.scenes import look_at

DIAG = 1.3  # about the diagonal of the test object's box


def moved_pair(tmp_path, T, source_cut=None, target_cut=None, seed=0):
    g = surface_field(6000, seed=seed, floaters=150)
    x = g.means[:, 0]
    src = cut(g, source_cut(x)) if source_cut else g
    tgt = cut(g, target_cut(x)) if target_cut else g
    write_ply(tmp_path / "source.ply", src.transformed(T))
    write_ply(tmp_path / "target.ply", tgt)
    return tmp_path / "source.ply", tmp_path / "target.ply", g


def check_inverse(est, T, rot_deg=0.1, trans_frac=0.002):
    """``est`` (target_from_source) undoes ``T`` (the move applied to the source)."""
    I = est @ T
    assert rotation_error_deg(I, np.eye(4)) < rot_deg
    assert np.linalg.norm(I[:3, 3]) < trans_frac * DIAG


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_moved_field_registers_back_to_the_identity(tmp_path, seed):
    rng = np.random.default_rng(seed)
    T = make_transform(rotation_from_quat(rng.normal(size=4)), rng.normal(size=3) * 2)
    a, b, _ = moved_pair(tmp_path, T, seed=seed)
    reg = register(RegisterConfig(source=a, target=b))
    check_inverse(reg.target_from_source, T)
    assert reg.overlap > 0.9 and reg.fitness > 0.8


def test_the_recipe_baseline_registers_a_moved_field_back(tmp_path):
    """benchmarks.registration's plain FPFH + RANSAC + ICP (the baseline #13 names) is no
    straw man: on an asymmetric field moved at random it finds the pose as ``register`` does."""
    from benchmarks.registration import recipe_pose

    rng = np.random.default_rng(5)
    T = make_transform(rotation_from_quat(rng.normal(size=4)), rng.normal(size=3) * 2)
    a, b, _ = moved_pair(tmp_path, T, seed=5)
    check_inverse(recipe_pose(a, b), T)


@pytest.mark.parametrize("method", list(Method))
def test_a_faint_field_registers_like_an_opaque_one(tmp_path, method):
    """A field of faint Gaussians only (opacity 0.06-0.25; a datagen bicycle at 96 px has a
    median of 0.07 after cleaning) registers back to its moved copy: none of it falls below
    the surface cut."""
    rng = np.random.default_rng(11)
    T = make_transform(rotation_from_quat(rng.normal(size=4)), [0.4, -0.7, 1.1])
    g = surface_field(6000, seed=3)
    opacity = rng.uniform(0.06, 0.25, len(g))
    g.opacity_logits[:] = np.log(opacity / (1 - opacity))
    write_ply(tmp_path / "source.ply", g.transformed(T))
    write_ply(tmp_path / "target.ply", g)
    reg = register(RegisterConfig(source=tmp_path / "source.ply", target=tmp_path / "target.ply", method=method))
    check_inverse(reg.target_from_source, T)


def test_a_faint_thin_part_is_surface_and_inside_the_box(tmp_path):
    g = surface_field(6000, seed=4)
    rod = np.arange(len(g)) >= 6000 - 1500  # surface_samples' last quarter: the leaning rod
    g.opacity_logits[rod] = np.log(0.08 / 0.92)  # opacity 0.08, the body stays opaque
    write_ply(tmp_path / "field.ply", g)
    f = load_field(tmp_path / "field.ply")
    lo, hi = np.percentile(g.means, [1, 99], axis=0)
    assert abs(f.diagonal / np.linalg.norm(hi - lo) - 1) < 0.02
    from scipy.spatial import cKDTree

    v = 0.02 * f.diagonal
    pts = surface_points(f.gaussians, v, CleanConfig.surface_opacity)[0]
    assert np.mean(cKDTree(pts).query(g.means[rod])[0] < v) > 0.95  # the rod is surface, all along


def test_partial_overlap(tmp_path):
    rng = np.random.default_rng(5)
    T = make_transform(rotation_from_quat(rng.normal(size=4)), [0.5, -1.0, 0.3])
    a, b, _ = moved_pair(tmp_path, T, source_cut=lambda x: x < 0.25, target_cut=lambda x: x > -0.25)
    reg = register(RegisterConfig(source=a, target=b))
    check_inverse(reg.target_from_source, T)
    assert 0.4 < reg.overlap < 0.95


def test_similarity_with_scale(tmp_path):
    rng = np.random.default_rng(6)
    T = make_transform(rotation_from_quat(rng.normal(size=4)), [0.2, 0.1, -0.4], 2.5)
    a, b, _ = moved_pair(tmp_path, T)
    reg = register(RegisterConfig(source=a, target=b, scale=True))
    check_inverse(reg.target_from_source, T)
    assert abs(reg.scale * 2.5 - 1) < 1e-3


def test_command_line_writes_the_transform_and_the_moved_fields(tmp_path, capsys):
    rng = np.random.default_rng(7)
    T = make_transform(rotation_from_quat(rng.normal(size=4)), [1.0, 2.0, 3.0])
    g = surface_field(6000, seed=0, floaters=150)
    g.sh = np.concatenate([g.sh, rng.normal(0, 0.2, (len(g), 3, 3)).astype(np.float32)], axis=1)  # degree 1
    write_ply(tmp_path / "source.ply", g.transformed(T))
    write_ply(tmp_path / "target.ply", g)
    out = tmp_path / "reg"
    assert main(["register", "--source", str(tmp_path / "source.ply"), "--target", str(tmp_path / "target.ply"),
                 "--out", str(out), "--apply"]) == 0
    rep = json.loads((out / "registration.json").read_text())
    est = np.array(rep["target_from_source"])
    check_inverse(est, T)
    assert rep["method"] == "fpfh" and rep["fitness"] > 0.8
    back = read_ply(out / "source_in_target.ply")  # every Gaussian, floaters too, SH rotated
    np.testing.assert_allclose(back.means, g.means, atol=2e-3)
    np.testing.assert_allclose(back.sh, g.sh, atol=5e-3)
    assert len(read_ply(out / "merged.ply")) == 2 * len(g)
    assert "registered" in capsys.readouterr().err


def test_without_out_the_transform_goes_to_stdout_and_nothing_is_written(tmp_path, capsys):
    T = make_transform(rotation_from_quat([0.3, 0.5, -0.2, 0.8]), [0.1, 0.2, 0.3])
    a, b, _ = moved_pair(tmp_path, T)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["register", "--source", str(a), "--target", str(b)]) == 0
    check_inverse(np.array(json.loads(capsys.readouterr().out)["target_from_source"]), T)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_fields_that_do_not_overlap_fail_clearly(tmp_path, capsys):
    a, b, _ = moved_pair(tmp_path, np.eye(4), source_cut=lambda x: x < -0.15, target_cut=lambda x: x > 0.15)
    out = tmp_path / "reg"
    assert main(["register", "--source", str(a), "--target", str(b), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "registration failed" in err and err.count("\n") == 1
    assert not out.exists()


def test_a_field_and_a_random_cloud_fail(tmp_path):
    write_ply(tmp_path / "object.ply", surface_field(6000))
    for seed in (3, 4):
        r = Gaussians.random(4000, sh_degree=0, seed=seed, extent=1.0)
        r.opacity_logits[:] = 3.0
        r.log_scales[:] = np.log(0.02)
        write_ply(tmp_path / f"random{seed}.ply", r)
    for source, target in (("object", "random3"), ("random4", "random3")):  # two volumes: no surface to judge by
        with pytest.raises(RegistrationFailed, match="registration failed"):
            register(RegisterConfig(source=tmp_path / f"{source}.ply", target=tmp_path / f"{target}.ply"))


def test_empty_and_transparent_fields_are_named(tmp_path, capsys):
    g = surface_field(2000)
    write_ply(tmp_path / "ok.ply", g)
    empty = cut(g, np.zeros(len(g), bool))
    write_ply(tmp_path / "empty.ply", empty)
    faint = surface_field(2000)
    faint.opacity_logits[:] = -6.0
    write_ply(tmp_path / "faint.ply", faint)
    for name, why in [("empty.ply", "no Gaussians"), ("faint.ply", "nothing to register")]:
        assert main(["register", "--source", str(tmp_path / name), "--target", str(tmp_path / "ok.ply")]) == 2
        err = capsys.readouterr().err
        assert str(tmp_path / name) in err and why in err and err.count("\n") == 1
    assert main(["register", "--source", str(tmp_path / "nope.ply"), "--target", str(tmp_path / "ok.ply")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bad_options_and_outputs(tmp_path, capsys):
    write_ply(tmp_path / "a.ply", surface_field(2000))
    args = ["register", "--source", str(tmp_path / "a.ply"), "--target", str(tmp_path / "a.ply")]
    assert main(args + ["--apply"]) == 2 and "needs --out" in capsys.readouterr().err
    assert main(args + ["--voxel", "0"]) == 2 and "--voxel must be > 0" in capsys.readouterr().err
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "notes.txt").write_text("mine")
    assert main(args + ["--out", str(tmp_path / "user")]) == 2
    assert (tmp_path / "user" / "notes.txt").read_text() == "mine"
    assert main(args + ["--out", str(tmp_path)]) == 2  # the folder holding the inputs


def test_cleaning_removes_floaters_and_what_no_camera_sees():
    from scipy.spatial import cKDTree

    surface = surface_field(4000)
    rng = np.random.default_rng(9)
    faint = surface_field(300, seed=2)  # near the surface but nearly transparent
    faint.opacity_logits[:] = -4.0
    lone = surface_field(60, seed=3)  # opaque, scattered in the empty space around
    lone.means = rng.uniform(-1.5, 1.5, (60, 3)).astype(np.float32)
    lone = cut(lone, cKDTree(surface.means).query(lone.means)[0] > 0.2)
    kept, removed = clean(merge([surface, faint, lone]), None, CleanConfig())
    assert removed["transparent"] == 300 and removed["isolated"] >= len(lone)
    assert np.all(cKDTree(surface.means).query(kept.means)[0] < 0.2)  # every lone floater went
    assert len(kept) >= 0.97 * len(surface)
    cams = [Camera(64, 64, intrinsics(60, 60, 32, 32), look_at(np.array(e, float), np.zeros(3)))
            for e in ([3, 0, 1], [0, 3, 1], [-3, 0, 1])]
    far = surface_field(500, seed=4)
    far.means = far.means + np.array([0, 0, 40.0], np.float32)  # above every camera's view
    kept, removed = clean(merge([surface_field(4000), far]), cams, CleanConfig())
    assert removed["outside_views"] >= 500 and np.all(kept.means[:, 2] < 5)


def test_trained_output_folder_is_read_with_its_cameras(tmp_path):
    out = tmp_path / "trained"
    out.mkdir()
    write_ply(out / "gaussians.ply", surface_field(3000))
    f = load_field(out)  # no config.json: no cameras, still a field
    assert f.cameras is None and f.path == out / "gaussians.ply"


def test_merge_pads_sh_degrees():
    a, b = surface_field(100), surface_field(50, seed=1)
    b.sh = np.concatenate([b.sh, np.ones((50, 8, 3), np.float32)], axis=1)
    m = merge([a, b])
    assert m.sh.shape == (150, 9, 3) and np.all(m.sh[:100, 1:] == 0)
    np.testing.assert_array_equal(m.sh[100:], b.sh)


def trained_folder(root, g, cameras, name):
    """A folder as ``core train`` leaves it: gaussians.ply and config.json naming its scene."""
    from core.io.transforms import Frame, write_transforms
    from tests.helpers.scenes import write_png

    scene = root / f"{name}_scene"
    frames = [Frame(write_png(scene / "images" / f"{name}{i}.png", c.width, c.height, seed=i), c)
              for i, c in enumerate(cameras)]
    write_transforms(scene / "transforms.json", frames)
    return output_folder(root / name, g, scene)


def test_trained_folders_give_a_carved_merge_and_a_scene_of_both_captures(tmp_path):
    from dataclasses import replace

    from core.io.scene import read_scene
    from core.register.carve import camera_in_target
    from tests.core.register.test_carve import haze, side_cameras

    rng = np.random.default_rng(11)
    T = make_transform(rotation_from_quat(rng.normal(size=4)), [0.4, 0.2, -0.3])  # target_from_source
    g = surface_field(5000)
    src = merge([g, haze(150, [1.2, 0.0, 0.1], seed=2)])  # haze where the target's cameras look through
    src_cams = [replace(c, cam_from_world=c.cam_from_world @ T) for c in side_cameras(-1.0)]
    a = trained_folder(tmp_path, src.transformed(np.linalg.inv(T)), src_cams, "a")
    b = trained_folder(tmp_path, surface_field(5000, seed=3), side_cameras(1.0), "b")
    out = tmp_path / "reg"
    reg = register(RegisterConfig(source=a, target=b, out=out, apply=True))
    check_inverse(reg.target_from_source @ np.linalg.inv(T), np.eye(4))
    rep = json.loads((out / "registration.json").read_text())
    assert rep["carved"]["source"] >= 140 and rep["carved"]["target"] > 0
    merged = read_ply(out / "merged.ply")
    assert len(merged) == 10150 - rep["carved"]["source"] - rep["carved"]["target"]
    frames = read_scene(out / "scene", load_points=False).frames
    assert len(frames) == 12
    for f, c in zip(frames[:6], src_cams):  # the source's cameras, moved into the target frame
        np.testing.assert_allclose(f.camera.cam_from_world, camera_in_target(c, reg.target_from_source).cam_from_world,
                                   atol=1e-6)


def test_photos_with_alpha_carve_background_haze(tmp_path):
    """A field whose photos have an alpha channel loses the Gaussians that fall on the
    transparent background in most views (haze a plain-background field leaves behind)."""
    from PIL import Image

    from core.io.transforms import Frame, write_transforms
    from tests.core.register.test_carve import haze, side_cameras

    g = surface_field(4000)
    fog = haze(200, [0.0, 0.0, 0.9], seed=4)  # above the object, against the background everywhere
    cams = side_cameras(1.0) + side_cameras(-1.0)
    scene = tmp_path / "scene"
    (scene / "images").mkdir(parents=True)
    frames = []
    for i, c in enumerate(cams):  # the object's silhouette as alpha: its surface points, projected
        p = g.means.astype(np.float64) @ c.cam_from_world[:3, :3].T + c.cam_from_world[:3, 3]
        uv = np.floor((p @ c.K.T)[:, :2] / p[:, 2:]).astype(int)
        rgba = np.zeros((c.height, c.width, 4), np.uint8)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < c.width) & (uv[:, 1] >= 0) & (uv[:, 1] < c.height)
        rgba[uv[ok, 1], uv[ok, 0]] = 255
        Image.fromarray(rgba).save(scene / "images" / f"{i}.png")
        frames.append(Frame(scene / "images" / f"{i}.png", c))
    write_transforms(scene / "transforms.json", frames)
    out = tmp_path / "trained"
    out.mkdir()
    write_ply(out / "gaussians.ply", merge([g, fog]))
    (out / "config.json").write_text(json.dumps({"scene": str(scene)}))
    f = load_field(out)
    assert f.removed["outside_silhouettes"] >= 190
    assert len(f.gaussians) >= 0.97 * len(g)
    from core.register.field import robust_box

    lo, hi = robust_box(g.means)
    assert f.diagonal <= 1.02 * np.linalg.norm(hi - lo)  # the box of the object, not of the haze


@pytest.mark.parametrize("seed", [0, 1])
def test_colour_tells_the_flips_of_a_symmetric_shape_apart(tmp_path, seed):
    """A plain box is the same shape under 180° turns; its faces' colours are not. The
    two fields sample the box independently (no point is in both)."""

    def painted_box(sample_seed):
        g = surface_field(6000, seed=sample_seed)
        n = g.means / np.array([0.5, 0.3, 0.2])  # on a face: one |coordinate| at the half size
        g = cut(g, np.all(np.abs(n) <= 1 + 1e-3, axis=1) & (np.abs(n).max(1) > 0.999))  # the box alone
        n = g.means / np.array([0.5, 0.3, 0.2])
        rgb = np.where(n[:, :1] > 0.99, [0.9, 0.1, 0.1], np.where(n[:, 1:2] > 0.99, [0.1, 0.8, 0.1], [0.4, 0.4, 0.4]))
        g.sh[:, 0] = ((rgb - 0.5) / 0.28209479177387814).astype(np.float32)
        return g

    g, other = painted_box(seed), painted_box(seed + 10)
    rng = np.random.default_rng(seed)
    T = make_transform(rotation_from_quat(rng.normal(size=4)), rng.normal(size=3))
    write_ply(tmp_path / "s.ply", other.transformed(T))
    write_ply(tmp_path / "t.ply", g)
    reg = register(RegisterConfig(source=tmp_path / "s.ply", target=tmp_path / "t.ply"))
    check_inverse(reg.target_from_source, T, rot_deg=1.0, trans_frac=0.01)


def test_surface_thickness_of_a_noisy_plane():
    from core.register.classical import surface_thickness

    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 1, (4000, 2))
    for sigma in (0.0, 0.01, 0.02):
        p = np.c_[xy, rng.normal(0, sigma, 4000)] if sigma else np.c_[xy, np.zeros(4000)]
        thickness, flatness = surface_thickness(p)
        assert 0.5 * sigma <= thickness <= 1.1 * sigma + 1e-9  # neighbours span ~2σ: a bit under σ
        assert flatness < 0.6 or sigma > 0.01  # σ near the neighbours' spacing reads as a volume
    assert surface_thickness(rng.uniform(0, 1, (4000, 3)))[1] > 0.65  # a volume is no surface


def thick(g: Gaussians, sigma: float, seed: int) -> Gaussians:
    """``g`` with its means scattered by ``sigma`` (a blurry trained surface)."""
    out = cut(g, np.ones(len(g), bool))
    out.means = (g.means + np.random.default_rng(seed).normal(0, sigma, g.means.shape)).astype(np.float32)
    return out


def test_thick_surfaces_are_judged_at_their_thickness(tmp_path):
    """Two blurry fields of one object (as small, short trainings give), aligned, put few
    points within 0.4 voxel of each other; the gate's distance follows their thickness, so
    the pair passes a gate it fails at 0.4 voxel, while sharp fields keep the 0.4-voxel gate."""
    from scipy.spatial import cKDTree

    from core.register.classical import make_cloud

    T = make_transform(rotation_from_quat([0.6, 0.2, -0.3, 0.7]), [0.3, 0.2, -0.5])
    g = surface_field(6000)
    v = 0.02 * DIAG
    write_ply(tmp_path / "target.ply", thick(g, 0.6 * v, 1))
    write_ply(tmp_path / "source.ply", thick(g, 0.6 * v, 2).transformed(T))
    reg = register(RegisterConfig(source=tmp_path / "source.ply", target=tmp_path / "target.ply", min_fitness=0.6))
    check_inverse(reg.target_from_source, T, rot_deg=1.5, trans_frac=0.01)
    assert 0.6 < reg.fitness_voxels <= 1.0
    cs, ct = (make_cloud(load_field(tmp_path / f"{n}.ply"), reg.voxel, CleanConfig.surface_opacity) for n in ("source", "target"))
    E = reg.target_from_source
    d = cKDTree(ct.fine).query(cs.fine @ E[:3, :3].T + E[:3, 3])[0]
    assert (d < 0.4 * reg.voxel).mean() < 0.6 <= reg.fitness  # refused at 0.4 voxel, accepted at its thickness
    write_ply(tmp_path / "sharp.ply", g)
    assert register(RegisterConfig(source=tmp_path / "sharp.ply", target=tmp_path / "sharp.ply")).fitness_voxels == 0.4


def test_principal_flips_map_a_symmetric_box_onto_itself():
    from scipy.spatial import cKDTree

    from core.register.classical import principal_flips
    from core.register.rigid import apply

    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(*(np.linspace(-s, s, n) for s, n in ((1.0, 21), (0.5, 11), (0.2, 5))),
                             indexing="ij"), -1).reshape(-1, 3)
    R = rotation_from_quat(rng.normal(size=4))
    box = g @ R.T + [3.0, -1.0, 2.0]  # a box grid, turned and moved
    flips = principal_flips(box)
    assert len(flips) == 3
    for F in flips:
        assert np.isclose(np.linalg.det(F[:3, :3]), 1.0) and np.allclose(F @ F, np.eye(4), atol=1e-9)
        assert not np.allclose(F, np.eye(4))
        assert cKDTree(box).query(apply(F, box))[0].max() < 1e-6
