"""Render and compare: which of a pose, its half-turns and its turns about an axis of
revolution the two captures' photos agree with.

Where two fields see different sides of a nearly symmetric object (a lighthouse, a tent, a
car), a half-turn about one of its principal axes lays the source's side onto the target's
other side, and the geometric judge (``classical.agreement``) prefers it to the true pose,
whose unshared part lands where the target has nothing. The photos tell them apart: under
the true pose each field, rendered through the other capture's cameras, shows the other
capture's texture where both see the same surface.

``photometric_error(T)``: for ``views`` training cameras of each field, the other field is
rendered through the camera moved by ``T`` (its inverse the other way) and compared with
the camera's photo (over white where the photo has alpha), on the pixels where the photo
shows the object and the other field renders a surface (alpha > 0.5) at the depth of the
camera's own field there (within 3 %; with a similarity, in one unit): elsewhere one field
looks through a part its own cameras never saw. Pixels where the other field shows a
surface the camera saw to be empty — outside the photo's silhouette (dilated
``SILHOUETTE_PX``), or more than ``FRONT_MARGIN`` in front of the camera's own surface —
count too, each as ``EMPTY_ERROR``: a wrong pose of a nearly symmetric object whose colours
happen to agree on the compared pixels still puts its unshared part there (datagen's
partial pairs: the sofas turned 180° show a surface in front of the camera's own on 0.06
of the object's pixels, at the truth 0.001). Mean absolute difference per pixel (over
channels), averaged over views and both directions; a view with fewer than ``MIN_PIXELS``
compared pixels counts as ``NO_MATCH``, or as its share of surfaces seen to be empty where
that is more (``view_error``). (For photos without alpha only the depth test finds empty
space.)

``best_turn`` keeps the pose or one of its half-turns (each drawn onto the target by a
short coarse ICP, ``drawn_in``, then refined) that still passes registration's fitness
test, whichever has the smallest error; it keeps ``est`` when either field, rendered
through its own cameras, differs from its own photos by more than ``MAX_OWN_RATIO`` of those
photos' contrast (mean absolute difference from their mean colour, on the object) (the
photos do not show that field: renamed, retouched, another capture's; or the field is too
rough, e.g. trained too briefly, for its renderings to tell poses apart).

A solid of revolution (a bucket, a lighthouse) fits its geometry under any turn about its
axis, and ICP keeps whichever the matcher gave (datagen's pairs: a bucket 123° off, a
lighthouse 11°). When two of the target's principal moments agree (``axis_of_revolution``),
``best_turn`` also turns the candidates that fit about as well as the best about that axis:
every 30° (each with a short ICP), then halving steps down to 1.875°, judged on half the
views, and keeps the result, as it is or refined by ICP, where all the views agree with it
strictly better and its fitness stays within ``CLOSE_FITNESS`` of the choice's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from .carve import camera_in_target, render, small_camera

MIN_PIXELS = 20  # pixels compared in a view for its error to count
NO_MATCH = 0.5  # a view's error when the two renderings do not share a surface there
DEPTH_MARGIN = 0.03  # relative depth within which two renderings show the same surface
MAX_OWN_RATIO = 0.5  # a field whose error on its own photos is more than this share of the photos' contrast is
# not judged by them: its renderings are too rough to tell poses apart. Relative, because a finely textured
# object has a larger error at the same quality: lego's 3000-step halves (31 dB) differ from their photos by
# 0.077, 0.37-0.45 of the contrast; datagen's 1000-step fields 0.30-0.49 (bicycles 1.1), 300-step ones
# 0.49-1.12, where judging them turned right poses wrong and mended none (README)
AXIS_RATIO = 0.85  # two principal moments at least this close: the third axis may be one of revolution
SWEEP_DEG = 30.0  # the turns tried about an axis of revolution (ICP's reach about it: about 15°)
FINEST_DEG = 1.875  # the last halving step about it
CLOSE_FITNESS = 0.8  # a half-turn is turned about the axis too when its fitness is at least this share of the best
EMPTY_ERROR = 1.0  # a pixel where the other field shows a surface this camera saw to be empty counts as this error
SILHOUETTE_PX = 2  # ... outside the photo's object mask dilated by this many pixels (the fields' edges are soft), or
FRONT_MARGIN = 0.1  # ... in front of the camera's own surface by more than this (relative depth)
SURFACE_ALPHA = 0.5  # a rendering shows a surface where its alpha exceeds this
FLIP_REACH = 3.0  # voxels: how far a half-turned pose is drawn onto the target before the fine ICP


def _photo(path, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The photo at ``width`` × ``height``: ``rgb [H, W, 3]`` over white, object mask ``[H, W]``."""
    from PIL import Image

    with Image.open(path) as im:
        has_alpha = "A" in im.getbands() or "transparency" in im.info
        a = np.asarray(im.convert("RGBA").resize((width, height), Image.BILINEAR), np.float32) / 255
    alpha = a[..., 3:] if has_alpha else np.ones_like(a[..., 3:])
    return a[..., :3] * alpha + (1 - alpha), alpha[..., 0] > 0.5


class Views:
    """A field's ``count`` training cameras (every len // count-th), made once for every
    candidate pose, each with: its photo (``photos``: ``rgb [H, W, 3]`` over white, object
    mask ``[H, W]`` bool, all true for photos without alpha, so that nothing lies outside
    them), the field's own depth through it (``depths [H, W]``) and where the field shows a
    surface (``surfaces [H, W]`` bool), and where the photo shows none (``outside [H, W]``
    bool: beyond its mask dilated ``SILHOUETTE_PX`` pixels, 4-connected steps)."""

    def __init__(self, field, count: int):
        frames = [f for f in field.frames or () if f.split == "train"]
        frames = frames[:: max(1, len(frames) // count)][:count]
        self.cameras = [small_camera(f.camera) for f in frames]
        self.photos = [_photo(f.image_path, c.width, c.height) for f, c in zip(frames, self.cameras)]
        renders = [render(field.gaussians, c) for c in self.cameras]
        self.depths = [d for _, _, d in renders]
        self.surfaces = [a > SURFACE_ALPHA for _, a, _ in renders]
        self.outside = [~binary_dilation(mask, iterations=SILHOUETTE_PX) for _, mask in self.photos]
        fits = [np.abs(r - rgb)[mask & own] for (r, _, _), (rgb, mask), own in zip(renders, self.photos,
                                                                                      self.surfaces)]
        self.own_error = float(np.mean([f.mean() if f.size else NO_MATCH for f in fits]))  # the field on its photos
        self.contrast = float(np.mean([np.abs(rgb[m] - rgb[m].mean(0)).mean() if m.any() else 0.0
                                       for rgb, m in self.photos]))  # the photos' own: mean |photo - its mean colour|

    @property
    def too_rough(self) -> bool:
        """The field is too far from its own photos, for their contrast, to be judged by them."""
        return self.own_error > MAX_OWN_RATIO * self.contrast

    def every(self, k: int) -> "Views":
        """Every ``k``-th of these views (a cheaper, coarser judge)."""
        from copy import copy

        part = copy(self)
        for name in ("cameras", "photos", "depths", "surfaces", "outside"):
            setattr(part, name, getattr(self, name)[::k])
        return part


def view_error(rgb, mask, depth, own, outside, r, a, d) -> tuple[float, bool]:
    """One view's error: the camera's photo (``rgb [H, W, 3]``, ``mask [H, W]``), its own
    field's depth and surface there (``depth`` in the other field's unit, ``own``) and where
    the photo shows none (``outside``), against the other field's rendering through it (``r``,
    alpha ``a``, depth ``d``); and whether the two share a surface there (``MIN_PIXELS``
    compared). Without one the error is ``NO_MATCH``, or the share of surfaces seen to be
    empty (at ``EMPTY_ERROR``, out of at least ``MIN_PIXELS``) where that is larger: a pose
    that lays the other field where the camera saw nothing is no better than one that
    shares a little."""
    surface = a > SURFACE_ALPHA
    same = mask & surface & (np.abs(d - depth) < DEPTH_MARGIN * np.maximum(depth, 1e-9))
    empty = surface & (outside | (mask & own & (d < (1 - FRONT_MARGIN) * depth)))
    n_same, n_empty = int(same.sum()), int(empty.sum())
    if n_same < MIN_PIXELS:
        return max(NO_MATCH, EMPTY_ERROR * n_empty / max(n_same + n_empty, MIN_PIXELS)), False
    diff = float(np.abs(r - rgb)[same].mean(-1).sum()) + EMPTY_ERROR * n_empty
    return diff / (n_same + n_empty), True


def one_way_error(other_from_this: np.ndarray, views: Views, other) -> tuple[float, bool]:
    """``other`` (a field) rendered through ``views``' cameras moved by ``other_from_this``
    (``[4, 4]``, a rigid move or a similarity from ``views``' field's frame into ``other``'s),
    against their photos: the mean ``view_error``, and whether any view shares a surface."""
    s = float(np.cbrt(np.linalg.det(other_from_this[:3, :3])))  # the other field's depths are s × this one's
    scores = [view_error(rgb, mask, s * depth, own, outside,
                         *render(other.gaussians, camera_in_target(cam, other_from_this)))
              for cam, (rgb, mask), depth, own, outside in zip(views.cameras, views.photos, views.depths,
                                                              views.surfaces, views.outside)]
    return float(np.mean([e for e, _ in scores])), any(shared for _, shared in scores)


def photometric_error(target_from_source: np.ndarray, src_views: Views, src, tgt_views: Views,
                      tgt) -> tuple[float, bool]:
    """Both directions' ``one_way_error``, averaged, and whether either shares a surface."""
    there, there_shared = one_way_error(target_from_source, src_views, tgt)
    back, back_shared = one_way_error(np.linalg.inv(target_from_source), tgt_views, src)
    return 0.5 * (there + back), there_shared or back_shared


@dataclass
class Judge:
    """The photos' error of a ``target_from_source`` (``photometric_error``) on these views of
    the two captures."""

    src_views: Views
    src: object  # the source Field
    tgt_views: Views
    tgt: object  # the target Field

    def error(self, target_from_source: np.ndarray) -> float:
        return self.measured(target_from_source)[0]

    def measured(self, target_from_source: np.ndarray) -> tuple[float, bool]:
        """The error, and whether any view shares a surface under this pose."""
        return photometric_error(target_from_source, self.src_views, self.src, self.tgt_views, self.tgt)

    def coarser(self) -> "Judge":
        """The same on every other view: half the cost, for searches."""
        return Judge(self.src_views.every(2), self.src, self.tgt_views.every(2), self.tgt)


@dataclass
class Axis:
    """A line in the target frame: where a solid of revolution's axis may lie."""

    centre: np.ndarray  # [3]
    direction: np.ndarray  # [3], unit

    def turn(self, deg: float) -> np.ndarray:
        """``[4, 4]`` the rotation by ``deg`` about this line: a move within the target frame."""
        from .rigid import make_transform, rotation_from_vector

        R = rotation_from_vector(np.radians(deg) * self.direction)
        return make_transform(R, self.centre - R @ self.centre)


def axis_of_revolution(points: np.ndarray, min_ratio: float = AXIS_RATIO) -> Axis | None:
    """The ``Axis`` of ``points [N, 3]`` (target frame) when two of their principal moments agree
    within ``min_ratio`` (the closest such pair): the third principal axis through their
    centroid, about which a solid of revolution (a bucket, a lighthouse) turns onto itself;
    None otherwise. (Two equal moments do not make a solid of revolution: a square tower has
    them too; the fitness and the photos judge each turn.)"""
    if len(points) < 3:
        return None
    c = points.mean(0)
    ev, axes = np.linalg.eigh(np.cov((points - c).T))
    ratios = [ev[0] / max(ev[1], 1e-30), ev[1] / max(ev[2], 1e-30)]
    k = int(np.argmax(ratios))
    if ratios[k] < min_ratio:
        return None
    return Axis(c, axes[:, 2] if k == 0 else axes[:, 0])


@dataclass
class Swept:
    """``about_axis``'s result: the pose found, its (coarser) error, the turn in degrees, and
    whether it moved at all."""

    target_from_source: np.ndarray  # [4, 4]
    error: float
    deg: float
    moved: bool


def about_axis(target_from_source: np.ndarray, error: float, axis: Axis, judge: Judge, cs, ct,
               scale: bool) -> Swept:
    """The turn of ``target_from_source`` about ``axis`` that ``judge`` agrees with best:
    every ``SWEEP_DEG`` (each turned pose given a short ICP on the coarse points: the axis
    through the centroid is only near the object's own), then halving steps from
    ``SWEEP_DEG / 2`` down to ``FINEST_DEG`` either way about the best. ``error``: the
    pose's own."""
    from .classical import coarse_icp

    best = (error, 0.0, target_from_source)
    for deg in np.arange(SWEEP_DEG, 360 - 1e-9, SWEEP_DEG):
        turned = coarse_icp(axis.turn(deg) @ target_from_source, cs, ct, scale, [1.5], iterations=10)
        best = min(best, (judge.error(turned), float(deg), turned), key=lambda b: b[0])
    step = SWEEP_DEG / 2
    while step >= FINEST_DEG:
        moved = [(best[1] + d, axis.turn(d) @ best[2]) for d in (step, -step)]
        best = min([best] + [(judge.error(M), deg, M) for deg, M in moved], key=lambda b: b[0])
        step /= 2
    error, deg, pose = best
    return Swept(pose, error, (deg + 180) % 360 - 180, pose is not target_from_source)


def best_turn(est, src, tgt, cs, ct, scale: bool, min_fitness: float = 0.0, views: int = 8):
    """``est`` (a ``classical.Estimate``) or one of its half-turns about the target cloud's
    principal axes (each ``drawn_in``, then refined by ICP; those below ``min_fitness`` left
    out), whichever the photos agree with best, with ``turn`` (0: ``est``, k: the half-turn
    about axis k) and ``photometric_error`` set; ``est`` itself when either field has no usable photos or no
    view shares a surface under any candidate. When the target has an axis of revolution
    (``axis_of_revolution``), the candidates that fit about as well as the best are turned
    about it (``turned_about_axis``). A turn's ``inliers`` are ``est``'s: RANSAC's count for
    the hypothesis it came from."""
    from dataclasses import replace

    from .classical import principal_flips, refine

    if not (src.cameras and tgt.cameras):
        return est
    try:
        sv = Views(src, views)
        if sv.too_rough:  # or the photos do not show this field
            return est
        tv = Views(tgt, views)
    except Exception:  # noqa: BLE001 - a photo moved, unreadable or odd: the geometric choice stands
        return est
    if tv.too_rough:
        return est
    judge = Judge(sv, src, tv, tgt)
    flips = principal_flips(ct.coarse)
    turns = []
    for k, F in enumerate(flips):
        start = drawn_in(F @ est.target_from_source, cs, ct, scale)
        turns.append((k + 1, refine(cs, ct, start, scale, est.inliers, est.correspondences)))
    candidates = [(0, est)] + [(k, e) for k, e in turns if e.fitness >= min_fitness]
    measured = [judge.measured(e.target_from_source) for _, e in candidates]
    if not any(shared for _, shared in measured):  # no view shares a surface under any candidate
        return est
    errors = [e for e, _ in measured]
    k, best = candidates[int(np.argmin(errors))]
    best = replace(best, photometric_error=float(min(errors)), turn=k)
    axis = axis_of_revolution(ct.coarse)
    if axis is None:
        return best
    starts = sweep_starts(candidates, errors, axis, flips)
    return turned_about_axis(best, starts, axis, judge, cs, ct, scale, min_fitness)


def drawn_in(target_from_source: np.ndarray, cs, ct, scale: bool) -> np.ndarray:
    """``target_from_source`` pulled onto the target by a short ICP on the coarse points, from
    ``FLIP_REACH`` voxels down: for the half-turns, which are about the target cloud's
    centroid; when the target shows only part of the object that centroid is off the
    object's own centre, so the turned source lands beside the true pose, beyond the fine
    ICP's 1.5 voxels (datagen's partial pairs: sofas 160–180° off refined from such a start,
    within 1° from this one)."""
    from .classical import coarse_icp

    return coarse_icp(target_from_source, cs, ct, scale, [FLIP_REACH, 1.5], iterations=15)


def sweep_starts(candidates, errors, axis: Axis, flips) -> list:
    """The ``(turn, estimate, degrees)`` to turn about ``axis``: among the candidates whose
    fitness is within ``CLOSE_FITNESS`` of the best one's (turns about the axis keep the
    fitness: a far lower one is no symmetry of the shape), the one the photos agree with
    best of the pose and its half-turn about that axis (one turn apart: that one counts as
    the pose turned 180 degrees more), and each other half-turn. Never empty: the fittest
    candidate is one of them."""
    u = axis.direction
    along = lambda k: k > 0 and u @ (flips[k - 1][:3, :3] + np.eye(3)) @ u / 2 > 0.98  # noqa: E731
    top = max(e.fitness for _, e in candidates)
    groups: dict[int, tuple] = {}
    for (k, e), err in zip(candidates, errors):
        g = 0 if along(k) else k
        if e.fitness >= CLOSE_FITNESS * top and (g not in groups or err < groups[g][0]):
            groups[g] = (err, k, e)
    return [(0 if along(k) else k, e, 180.0 if along(k) else 0.0) for _, k, e in groups.values()]


def turned_about_axis(best, starts, axis: Axis, judge: Judge, cs, ct, scale: bool, min_fitness: float):
    """``best``, or the best of ``starts`` turned about ``axis`` by ``about_axis`` (on
    ``judge.coarser()``), as it is or refined by ICP: whichever all the views agree with
    strictly better, among those whose fitness keeps ``min_fitness`` and ``CLOSE_FITNESS`` of
    ``best``'s (about such an axis the geometry barely constrains the pose, and the fine ICP
    can turn it where the surface's small departures pull). ``axial_deg`` records how far it
    was turned (0 when ``best`` stands)."""
    from dataclasses import replace

    from .classical import refine, scored

    coarse = judge.coarser()
    sweeps = [(k, e, offset, about_axis(e.target_from_source, coarse.error(e.target_from_source), axis, coarse,
                                        cs, ct, scale)) for k, e, offset in starts]
    k, e, offset, swept = min(sweeps, key=lambda s: s[3].error)
    if not swept.moved:  # the best start's own pose stands: it is best or one best beat on all views
        return replace(best, axial_deg=0.0)
    pose = swept.target_from_source
    as_is = scored(cs, ct, pose, e.inliers, e.correspondences)
    options = [(best.photometric_error, best), (judge.error(pose), as_is)]
    fine = refine(cs, ct, pose, scale, e.inliers, e.correspondences)
    options.append((judge.error(fine.target_from_source), fine))
    floor = max(min_fitness, CLOSE_FITNESS * best.fitness)
    error, chosen = min([(x, o) for x, o in options if o is best or o.fitness >= floor], key=lambda o: o[0])
    if chosen is best:
        return replace(best, axial_deg=0.0)
    deg = abs((swept.deg + offset + 180) % 360 - 180)
    return replace(chosen, photometric_error=float(error), turn=k, axial_deg=deg)
