"""Render and compare: a symmetric shape's half-turns told apart by the captures' photos."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.gaussians import SH_C0, Gaussians, quat_from_rotation, rotation_from_quat
from core.register.classical import make_cloud, principal_flips, refine
from core.register.field import CleanConfig, load_field
from core.register.carve import render
from core.register.photometric import axis_of_revolution, best_turn, sweep_starts
from core.register.rigid import make_transform, rotation_error_deg
from tests.core.register.test_carve import side_cameras
from tests.helpers.fields import output_folder


def painted_box(n: int = 6000, seed: int = 0) -> Gaussians:
    """Flat opaque Gaussians on a 1 × 0.6 × 0.4 box: the same shape under a half-turn about
    any of its axes, but painted by x and y, which every half-turn changes."""
    rng = np.random.default_rng(seed)
    size = np.array([1.0, 0.6, 0.4])
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]])
    axis = rng.choice(3, size=n, p=areas / areas.sum())
    side = rng.choice([-1.0, 1.0], size=n)
    p = rng.uniform(-0.5, 0.5, (n, 3)) * size
    p[np.arange(n), axis] = 0.5 * side * size[axis]
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = side
    colors = np.c_[0.5 + 0.8 * p[:, 0], 0.5 + 1.2 * p[:, 1], np.full(n, 0.4)]
    return flat_gaussians(p, normals, colors)


def painted_cylinder(n: int = 6000, seed: int = 0, h: float = 1.2) -> Gaussians:
    """Flat opaque Gaussians on a closed cylinder about z (radius 0.4, height ``h``): the same
    shape under any turn about its axis, painted by the angle about it, which every turn
    changes."""
    rng = np.random.default_rng(seed)
    r = 0.4
    areas = np.array([2 * np.pi * r * h, np.pi * r * r, np.pi * r * r])  # side, top, bottom
    part = rng.choice(3, size=n, p=areas / areas.sum())
    theta = rng.uniform(0, 2 * np.pi, n)
    rho = np.where(part == 0, r, r * np.sqrt(rng.uniform(0, 1, n)))
    z = np.where(part == 0, rng.uniform(-h / 2, h / 2, n), np.where(part == 1, h / 2, -h / 2))
    p = np.c_[rho * np.cos(theta), rho * np.sin(theta), z]
    normals = np.where((part == 0)[:, None], np.c_[np.cos(theta), np.sin(theta), np.zeros(n)],
                       np.c_[np.zeros((n, 2)), np.where(part == 1, 1.0, -1.0)])
    colors = np.c_[0.5 + 0.35 * np.cos(theta), 0.5 + 0.35 * np.sin(theta), 0.5 + 0.3 * np.cos(2 * theta)]
    return flat_gaussians(p, normals, colors)


def flat_gaussians(p: np.ndarray, normals: np.ndarray, colors: np.ndarray) -> Gaussians:
    """Opaque discs at ``p [N, 3]`` facing ``normals [N, 3]`` with degree-0 ``colors [N, 3]``."""
    frames = []
    for nn in normals:
        a = np.array([1.0, 0, 0]) if abs(nn[0]) < 0.9 else np.array([0, 1.0, 0])
        u = np.cross(nn, a) / np.linalg.norm(np.cross(nn, a))
        frames.append(quat_from_rotation(np.stack([u, np.cross(nn, u), nn], axis=1)))
    n = len(p)
    return Gaussians(p.astype(np.float32), np.array(frames, np.float32),
                     np.log(np.tile([0.02, 0.02, 0.002], (n, 1))).astype(np.float32), np.full(n, 3.0, np.float32),
                     ((colors - 0.5) / SH_C0)[:, None, :].astype(np.float32))


def capture(root, g: Gaussians, cameras, name: str, noise: bool = False, photos_of: Gaussians | None = None):
    """A trained output folder of ``g`` whose photos are ``g`` (or ``photos_of``) rendered
    through ``cameras`` (RGBA), or random noise with ``noise``."""
    from PIL import Image

    from core.io.transforms import Frame, write_transforms

    scene = root / f"{name}_scene"
    (scene / "images").mkdir(parents=True)
    frames = []
    for i, cam in enumerate(cameras):
        rgb, alpha, _ = render(g if photos_of is None else photos_of, cam)
        rgba = np.dstack([rgb, alpha]) if not noise else np.random.default_rng(i).random((cam.height, cam.width, 4))
        path = scene / "images" / f"{i}.png"
        Image.fromarray((255 * np.clip(rgba, 0, 1) + 0.5).astype(np.uint8), "RGBA").save(path)
        frames.append(Frame(path, cam))
    write_transforms(scene / "transforms.json", frames)
    return output_folder(root / name, g, scene)


def two_captures(tmp_path, noise: bool = False, scale: float = 1.0, shape=painted_box, sides=(-1.0, 1.0)):
    """Two captures of a painted ``shape`` from ``sides`` (x of that sign; by default the
    opposite sides), each field sampled on its own (no Gaussian in both: the shape's
    symmetries fit the geometry as well as the truth does), the source in a frame moved by
    ``T`` (a similarity of ``scale``)."""
    T = make_transform(rotation_from_quat([0.4, -0.3, 0.8, 0.2]), [0.6, -0.2, 0.3], scale)  # target_from_source
    src_cams = [camera_in_source(c, T) for c in side_cameras(sides[0])]
    a = capture(tmp_path, shape(seed=1).transformed(np.linalg.inv(T)), src_cams, "a", noise)
    b = capture(tmp_path, shape(seed=2), side_cameras(sides[1]), "b", noise)
    src, tgt = load_field(a), load_field(b)
    v_t = 0.02 * tgt.diagonal
    v_s = 0.02 * src.diagonal if scale != 1.0 else v_t  # as register_fields takes them
    opaque = CleanConfig.surface_opacity
    return T, src, tgt, make_cloud(src, v_s, opaque), make_cloud(tgt, v_t, opaque)


def camera_in_source(cam, T):
    """A camera of the target frame in the source frame (``T`` = target_from_source, s·R)."""
    M = cam.cam_from_world @ T
    M[:3] /= np.cbrt(np.linalg.det(T[:3, :3]))
    return replace(cam, cam_from_world=M)


@pytest.fixture(scope="module")
def painted(tmp_path_factory):
    return two_captures(tmp_path_factory.mktemp("painted"))


@pytest.mark.parametrize("k", [0, 1, 2])
def test_the_photos_turn_a_half_turned_box_back(painted, k):
    T, src, tgt, cs, ct = painted
    F = principal_flips(ct.coarse)[k]
    wrong = refine(cs, ct, F @ T, False, 10, 10)  # the box is its own half-turn: ICP keeps it
    right = refine(cs, ct, T, False, 10, 10)
    assert rotation_error_deg(wrong.target_from_source, T) > 170
    assert abs(wrong.fitness - right.fitness) < 0.1  # the geometry cannot tell them apart
    chosen = best_turn(wrong, src, tgt, cs, ct, False)
    assert rotation_error_deg(chosen.target_from_source, T) < 1.0
    assert chosen.photometric_error < 0.05 and chosen.turn == k + 1
    kept = best_turn(right, src, tgt, cs, ct, False)
    assert rotation_error_deg(kept.target_from_source, T) < 1.0 and kept.turn == 0


def test_a_similarity_is_compared_in_one_unit(tmp_path):
    """The source's frame is 1.7 times the target's: its depths are compared after scaling."""
    T, src, tgt, cs, ct = two_captures(tmp_path, scale=1.7)
    wrong = refine(cs, ct, principal_flips(ct.coarse)[0] @ T, True, 10, 10)
    chosen = best_turn(wrong, src, tgt, cs, ct, True)
    assert rotation_error_deg(chosen.target_from_source, T) < 1.0 and chosen.photometric_error < 0.05


def test_photos_that_do_not_show_the_fields_leave_the_pose_as_it_is(tmp_path):
    T, src, tgt, cs, ct = two_captures(tmp_path, noise=True)
    wrong = refine(cs, ct, principal_flips(ct.coarse)[0] @ T, False, 10, 10)
    kept = best_turn(wrong, src, tgt, cs, ct, False)
    assert kept is wrong and kept.photometric_error is None


@pytest.mark.parametrize("h", [1.2, 0.3])  # tall: the axis has the largest moment; squat: the smallest
def test_the_axis_of_revolution_is_found_only_where_two_moments_agree(h):
    c = painted_cylinder(h=h).means.astype(np.float64)
    R = rotation_from_quat([0.4, -0.3, 0.8, 0.2])
    axis = axis_of_revolution(c @ R.T + [1.0, 2.0, 3.0])
    assert abs(abs(axis.direction @ R[:, 2]) - 1) < 1e-3  # the cylinder's z, moved with it
    assert np.linalg.norm(axis.centre - [1.0, 2.0, 3.0]) < 0.02
    assert axis_of_revolution(painted_box().means.astype(np.float64)) is None  # moments 1 : 0.6² : 0.4²


@pytest.fixture(scope="module", params=[1.2, 0.3], ids=["tall", "squat"])
def cylinder(tmp_path_factory, request):
    shape = lambda seed: painted_cylinder(seed=seed, h=request.param)  # noqa: E731
    return two_captures(tmp_path_factory.mktemp("cylinder"), shape=shape, sides=(-1.0, -1.0))


@pytest.mark.parametrize("deg", [100.0, -12.0])
def test_the_photos_turn_a_solid_of_revolution_back_about_its_axis(cylinder, deg):
    """The source's pose turned about the cylinder's axis: ICP keeps it (the shape is its
    own turn), the half-turns do not undo it; the turns about the axis do, to a few degrees
    (the search halves its step down to 1.875°), where the paint agrees again."""
    T, src, tgt, cs, ct = cylinder
    wrong = refine(cs, ct, axis_of_revolution(ct.coarse).turn(deg) @ T, False, 10, 10)
    off = rotation_error_deg(wrong.target_from_source, T)  # what the turn about the axis must undo
    assert off > 0.8 * abs(deg)
    chosen = best_turn(wrong, src, tgt, cs, ct, False)
    assert rotation_error_deg(chosen.target_from_source, T) < 2.0
    assert chosen.turn == 0 and abs(chosen.axial_deg - off) < 6.0  # nominal: the ICPs move it a few degrees more


def test_the_sweep_starts_from_the_fittest_candidates_only():
    """Of the pose and its half-turn about the axis (one group) the photos' choice, of the
    other half-turns those within CLOSE_FITNESS of the best fitness; never none."""
    from core.register.classical import Estimate
    from core.register.photometric import Axis

    axis = Axis(np.zeros(3), np.array([0.0, 0.0, 1.0]))
    flips = [np.diag([-1.0, -1.0, 1.0, 1.0]), np.diag([1.0, -1.0, -1.0, 1.0]), np.diag([-1.0, 1.0, -1.0, 1.0])]
    est = lambda f: Estimate(np.eye(4), 10, 20, f, 0.1, 0.5)  # noqa: E731
    candidates = [(0, est(0.9)), (1, est(0.5)), (2, est(0.88)), (3, est(0.3))]  # flip 1 is about the axis
    starts = sweep_starts(candidates, [0.2, 0.1, 0.3, 0.05], axis, flips)
    assert [(k, e.fitness, off) for k, e, off in starts] == [(0, 0.9, 0.0), (2, 0.88, 0.0)]
    starts = sweep_starts(candidates, [0.2, 0.1, 0.3, 0.05], axis, [flips[1]] * 3)
    assert {k for k, _, _ in starts} == {0, 2}  # with no flip along the axis each half-turn is its own
    fitter = [(0, est(0.5)), (1, est(0.9))]  # the half-turn about the axis fits far better
    assert [(k, off) for k, _, off in sweep_starts(fitter, [0.1, 0.2], axis, flips)] == [(0, 180.0)]


def bumped_box(n: int = 6000, seed: int = 0) -> Gaussians:
    """A 1 × 0.6 × 0.4 box with a 0.2-unit block on top of its +x end, all one colour: its
    half-turns about z or y move the block where the photos show nothing, and the colour
    cannot tell them from the truth."""
    rng = np.random.default_rng(seed)
    box = painted_box(n, seed)
    block = rng.uniform([0.3, -0.1, 0.2], [0.5, 0.1, 0.4], (n // 6, 3))
    face = rng.integers(0, 3, len(block))  # a point on one of the block's faces (top, ±x, ±y)
    sign = rng.choice([-1.0, 1.0], len(block))
    block[face == 0, 2] = 0.4
    block[face == 1, 0] = np.where(sign[face == 1] > 0, 0.5, 0.3)
    block[face == 2, 1] = 0.1 * sign[face == 2]
    normals = np.zeros_like(block)
    normals[face == 0, 2] = 1.0
    normals[face == 1, 0] = sign[face == 1]
    normals[face == 2, 1] = sign[face == 2]
    top = flat_gaussians(block, normals, np.full((len(block), 3), 0.6))
    box.sh[:] = top.sh[0]
    return Gaussians(*(np.concatenate([getattr(box, k), getattr(top, k)]) for k in
                       ("means", "quats", "log_scales", "opacity_logits", "sh")))


def test_a_surface_where_the_photos_saw_empty_space_counts_against_the_pose(tmp_path):
    """One colour all over: the half-turn about z fits the colour as well as the truth does
    (the compared pixels' error alone is the same), but it puts the block where the other
    capture's cameras saw background, or in front of what they saw."""
    from core.register.photometric import Judge, Views

    T, src, tgt, cs, ct = two_captures(tmp_path, shape=bumped_box)
    flips = principal_flips(ct.coarse)
    z = int(np.argmax([F[2, 2] for F in flips]))  # the half-turn about z (it keeps z: F[2, 2] = 1)
    wrong = refine(cs, ct, flips[z] @ T, False, 10, 10)
    assert rotation_error_deg(wrong.target_from_source, T) > 170
    judge = Judge(Views(src, 6), src, Views(tgt, 6), tgt)
    right = refine(cs, ct, T, False, 10, 10)
    assert judge.error(right.target_from_source) < 0.5 * judge.error(wrong.target_from_source)
    chosen = best_turn(wrong, src, tgt, cs, ct, False)
    assert rotation_error_deg(chosen.target_from_source, T) < 1.0


def test_a_turned_pose_beside_the_truth_is_drawn_onto_the_target():
    """Two overlapping parts of one surface, sampled a third of a voxel thick as trained
    fields are; the start turned 30° and moved 5 voxels, as a half-turn about a partial
    target's centroid lands (datagen's partial sofas: 30–40°, 6–8 voxels): the fine ICP
    alone stalls on the thick surfaces, drawn in first it comes back."""
    from core.register.classical import cloud_from_points
    from core.register.photometric import drawn_in
    from core.register.rigid import apply, rotation_from_vector

    rng = np.random.default_rng(0)
    x, y = rng.uniform(-1, 1, (2, 16000)) * [[1.0], [0.6]]
    p = np.c_[x, y, 0.15 * np.cos(3 * x) * np.cos(4 * y) + 0.1 * np.cos(5 * x * y)]  # target frame
    T = make_transform(rotation_from_quat([0.4, -0.3, 0.8, 0.2]), [0.6, -0.2, 0.3])  # target_from_source
    v = 0.03
    thick = lambda q: q + rng.normal(0, 0.3 * v, q.shape)  # noqa: E731
    src, tgt = apply(np.linalg.inv(T), thick(p[x < 0.3])), thick(p[x > -0.3])
    cs = cloud_from_points(src[::4], np.zeros((len(src[::4]), 3)), src[::2], v)
    ct = cloud_from_points(tgt[::4], np.zeros((len(tgt[::4]), 3)), tgt[::2], v)
    c = tgt.mean(0)
    R = rotation_from_vector(np.radians(30) * np.array([0, 0.6, 0.8]))
    start = make_transform(R, c - R @ c + 5 * v * np.array([0.8, 0.6, 0])) @ T
    alone = refine(cs, ct, start, False, 10, 10).target_from_source
    drawn = refine(cs, ct, drawn_in(start, cs, ct, False), False, 10, 10).target_from_source
    off = lambda M: np.linalg.norm(apply(M, src) - apply(T, src), axis=1).mean() / v  # noqa: E731  voxels
    assert rotation_error_deg(alone, T) > 5 and off(alone) > 3  # out of the fine ICP's reach (15°, 5.7 v)
    assert rotation_error_deg(drawn, T) < 2 and off(drawn) < 1.5  # as ICP from the truth ends: 1.2° (thick)


def test_a_view_where_the_other_field_lies_only_in_empty_space_is_no_better_than_one_it_shares():
    """Counted by hand on a 40 × 40 view whose photo shows a disc at depth 1: the other
    field laid entirely outside the disc shares nothing but must score worse than a pose
    that shares 30 pixels and shows 500 beside them, and nothing rendered at all is
    ``NO_MATCH`` (no surface shared, nothing seen to be empty)."""
    from core.register.photometric import NO_MATCH, SILHOUETTE_PX, view_error

    yy, xx = np.mgrid[:40, :40]
    mask = (yy - 20) ** 2 + (xx - 20) ** 2 < 8 ** 2
    from scipy.ndimage import binary_dilation

    outside = ~binary_dilation(mask, iterations=SILHOUETTE_PX)
    rgb, depth = np.full((40, 40, 3), 0.5, np.float32), np.ones((40, 40), np.float32)

    def other(alpha):
        return np.full((40, 40, 3), 0.6, np.float32), alpha.astype(np.float32), np.ones((40, 40), np.float32)

    args = (rgb, mask, depth, mask, outside)
    beside, shared = view_error(*args, *other(outside))
    assert not shared and beside == pytest.approx(1.0)  # every rendered pixel is empty space
    little = outside & (yy < 20)
    little[np.nonzero(mask)[0][:30], np.nonzero(mask)[1][:30]] = True
    n_empty = int((little & outside).sum())
    partly, shared = view_error(*args, *other(little))
    assert shared and partly == pytest.approx((30 * 0.1 + n_empty) / (30 + n_empty), rel=1e-5)
    assert beside > partly
    assert view_error(*args, *other(np.zeros((40, 40), bool))) == (NO_MATCH, False)


def checkered_box(n: int = 6000, seed: int = 0) -> Gaussians:
    """``painted_box`` with a fine checker of ±0.3 over its paint, fixed in space (both
    captures see the same texture): photos of high contrast."""
    g = painted_box(n, seed)
    checker = np.sign(np.sin(40 * g.means).prod(1))[:, None]
    g.sh[:, 0] += (0.3 * checker / SH_C0).astype(np.float32)
    return g


def test_a_finely_textured_field_is_judged_though_it_differs_from_its_photos_more(tmp_path):
    """Fields whose colours are off their photos by a noise of ±0.6 a Gaussian (own error above 0.06,
    the absolute bound of before: lego's 31 dB halves sit at 0.077) but small beside the
    photos' contrast: the photos still turn a half-turned box back. Noise photos, whose
    field is far off them for any contrast, still leave the pose as it is (the test above)."""
    from core.register.photometric import Views

    T = make_transform(rotation_from_quat([0.4, -0.3, 0.8, 0.2]), [0.6, -0.2, 0.3])  # target_from_source
    rng = np.random.default_rng(7)
    folders = []
    for name, side, seed, move in (("a", -1.0, 1, np.linalg.inv(T)), ("b", 1.0, 2, np.eye(4))):
        truth = checkered_box(seed=seed)
        field = checkered_box(seed=seed)
        field.sh[:, 0] += (rng.uniform(-0.6, 0.6, (len(field), 3)) / SH_C0).astype(np.float32)
        cams = side_cameras(side) if name == "b" else [camera_in_source(c, T) for c in side_cameras(side)]
        folders.append(capture(tmp_path, field.transformed(move), cams, name, photos_of=truth.transformed(move)))
    src, tgt = load_field(folders[0]), load_field(folders[1])
    v = 0.02 * tgt.diagonal
    cs, ct = make_cloud(src, v, CleanConfig.surface_opacity), make_cloud(tgt, v, CleanConfig.surface_opacity)
    views = Views(src, 8)
    assert views.own_error > 0.06 and not views.too_rough
    wrong = refine(cs, ct, principal_flips(ct.coarse)[2] @ T, False, 10, 10)
    assert rotation_error_deg(wrong.target_from_source, T) > 170
    chosen = best_turn(wrong, src, tgt, cs, ct, False)
    assert rotation_error_deg(chosen.target_from_source, T) < 1.0
