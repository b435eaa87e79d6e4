"""Render and compare: which of a pose and its half-turns the two captures' photos agree with.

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
looks through a part its own cameras never saw. Mean absolute difference per pixel and
channel, averaged over views and both directions; a view with fewer than ``MIN_PIXELS``
such pixels counts as ``NO_MATCH``. ``best_turn`` keeps the pose or one of its ICP-refined
half-turns that still passes registration's fitness test, whichever has the smallest
error; it keeps ``est`` when either field, rendered through its own cameras, differs from
its own photos by more than ``MAX_OWN_ERROR`` (the photos do not show that field:
renamed, retouched, another capture's).
"""

from __future__ import annotations

import numpy as np

from .carve import camera_in_target, render, small_camera

MIN_PIXELS = 20  # pixels compared in a view for its error to count
NO_MATCH = 0.5  # a view's error when the two renderings do not share a surface there
DEPTH_MARGIN = 0.03  # relative depth within which two renderings show the same surface
MAX_OWN_ERROR = 0.2  # a field further than this from its own photos is not judged by them


def _photo(path, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The photo at ``width`` × ``height``: ``rgb [H, W, 3]`` over white, object mask ``[H, W]``."""
    from PIL import Image

    with Image.open(path) as im:
        has_alpha = "A" in im.getbands() or "transparency" in im.info
        a = np.asarray(im.convert("RGBA").resize((width, height), Image.BILINEAR), np.float32) / 255
    alpha = a[..., 3:] if has_alpha else np.ones_like(a[..., 3:])
    return a[..., :3] * alpha + (1 - alpha), alpha[..., 0] > 0.5


class Views:
    """A field's ``count`` training cameras (every len // count-th) with their photos and the field's
    own depth through each, made once for every candidate pose."""

    def __init__(self, field, count: int):
        frames = [f for f in field.frames or () if f.split == "train"]
        frames = frames[:: max(1, len(frames) // count)][:count]
        self.cameras = [small_camera(f.camera) for f in frames]
        self.photos = [_photo(f.image_path, c.width, c.height) for f, c in zip(frames, self.cameras)]
        renders = [render(field.gaussians, c) for c in self.cameras]
        self.depths = [d for _, _, d in renders]
        fits = [np.abs(r - rgb)[mask & (a > 0.5)] for (r, a, _), (rgb, mask) in zip(renders, self.photos)]
        self.own_error = float(np.mean([f.mean() if f.size else NO_MATCH for f in fits]))  # the field on its photos


def one_way_error(other_from_this: np.ndarray, views: Views, other) -> float:
    """``other`` (a field) rendered through ``views``' cameras moved by ``other_from_this``,
    against their photos (see the module doc)."""
    s = float(np.cbrt(np.linalg.det(other_from_this[:3, :3])))  # the other field's depths are s × this one's
    errors = []
    for cam, (rgb, mask), depth in zip(views.cameras, views.photos, views.depths):
        r, a, d = render(other.gaussians, camera_in_target(cam, other_from_this))
        same = mask & (a > 0.5) & (np.abs(d - s * depth) < DEPTH_MARGIN * s * np.maximum(depth, 1e-9))
        errors.append(float(np.abs(r - rgb)[same].mean()) if same.sum() >= MIN_PIXELS else NO_MATCH)
    return float(np.mean(errors))


def photometric_error(target_from_source: np.ndarray, src_views: Views, src, tgt_views: Views, tgt) -> float:
    """Both directions' ``one_way_error``, averaged."""
    return 0.5 * (one_way_error(target_from_source, src_views, tgt)
                  + one_way_error(np.linalg.inv(target_from_source), tgt_views, src))


def best_turn(est, src, tgt, cs, ct, scale: bool, min_fitness: float = 0.0, views: int = 8):
    """``est`` (a ``classical.Estimate``) or one of its half-turns about the target cloud's
    principal axes (each refined by ICP; those below ``min_fitness`` left out), whichever the
    photos agree with best, with ``turn`` (0: ``est``, k: the half-turn about axis k) and
    ``photometric_error`` set; ``est`` itself when either field has no usable photos or no
    view shares a surface under any candidate. A turn's ``inliers`` are ``est``'s: RANSAC's
    count for the hypothesis it came from."""
    from dataclasses import replace

    from .classical import principal_flips, refine

    if not (src.cameras and tgt.cameras):
        return est
    try:
        sv = Views(src, views)
        if sv.own_error > MAX_OWN_ERROR:  # the photos do not show this field
            return est
        tv = Views(tgt, views)
    except Exception:  # noqa: BLE001 - a photo moved, unreadable or odd: the geometric choice stands
        return est
    if tv.own_error > MAX_OWN_ERROR:
        return est
    turns = [(k + 1, refine(cs, ct, F @ est.target_from_source, scale, est.inliers, est.correspondences))
             for k, F in enumerate(principal_flips(ct.coarse))]
    candidates = [(0, est)] + [(k, e) for k, e in turns if e.fitness >= min_fitness]
    errors = [photometric_error(e.target_from_source, sv, src, tv, tgt) for _, e in candidates]
    if min(errors) >= NO_MATCH:  # no view shares a surface under any candidate: nothing measured
        return est
    k, best = candidates[int(np.argmin(errors))]
    return replace(best, photometric_error=float(min(errors)), turn=k)
