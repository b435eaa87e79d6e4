"""Free-space carving before two registered fields are merged.

A field trained from one side of a scene holds Gaussians that only its own cameras
constrain: behind the object as seen from them, or haze that looked like background from
where they stood. Seen from the other field's cameras those Gaussians sit in space the
other capture *saw to be empty*. So, for each Gaussian of field A and each camera of B
that sees it, B's rendering at that pixel votes "empty" when B saw through that depth —
B's alpha is low (background all along the ray), or B's surface (expected depth) lies
more than ``margin`` (relative) behind the Gaussian. A Gaussian with at least
``min_empty`` of its views voting empty is removed. Gaussians behind B's surfaces, or
where no B camera looks, stay: B knows nothing against them. Cameras and both fields must
be in one frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cameras import Camera, change_world, pixels_in_image
from ..gaussians import Gaussians

MAX_SIDE = 160  # renders for the votes are at most this many pixels wide or high


@dataclass
class CarveConfig:
    margin: float = 0.05  # relative depth in front of the other field's surface that counts as empty
    min_alpha: float = 0.5  # the other field's alpha above which its depth is a surface
    empty_alpha: float = 0.05  # ... and below which the whole ray is empty
    min_empty: float = 0.5  # fraction of a Gaussian's views voting empty that removes it


def small_camera(cam: Camera) -> Camera:
    """``cam`` at most ``MAX_SIDE`` pixels wide or high (the renders that judge a pose or a vote)."""
    from dataclasses import replace

    f = min(1.0, MAX_SIDE / max(cam.width, cam.height))
    w, h = max(1, round(cam.width * f)), max(1, round(cam.height * f))
    K = cam.K.copy()
    K[0] *= w / cam.width
    K[1] *= h / cam.height
    return replace(cam, width=w, height=h, K=K)


def render(g: Gaussians, cam: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``rgb [H, W, 3]`` over white, ``alpha [H, W]`` and expected ``depth [H, W]`` of ``g``."""
    import torch

    from ..splat.render import rasterize

    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)  # noqa: E731
    with torch.no_grad():
        out = rasterize(t(g.means), t(g.quats), t(g.log_scales), t(g.opacity_logits), t(g.sh), t(cam.K),
                        t(cam.cam_from_world), cam.width, cam.height, background=torch.ones(3))
    return out.rgb.numpy(), out.alpha.numpy(), out.depth.numpy()


@dataclass
class Votes:
    """Per Gaussian ``[N]``: views that see it (in their image), that show it unoccluded (a
    surface at or behind its depth, within the margin), and that show its place empty."""

    seen: np.ndarray
    visible: np.ndarray
    empty: np.ndarray


def votes(g: Gaussians, other: Gaussians, cameras: list[Camera], cfg: CarveConfig) -> Votes:
    """What ``other`` (rendered through ``cameras``) says about each Gaussian of ``g``."""
    v = Votes(*(np.zeros(len(g), np.int64) for _ in range(3)))
    means = g.means.astype(np.float64)
    for cam in cameras:
        small = small_camera(cam)
        _, alpha, depth = render(other, small)
        inside, x, y, zi = pixels_in_image(small.K, small.cam_from_world, means, small.width, small.height)
        a, d = alpha[y, x], depth[y, x]
        surface = a > cfg.min_alpha
        free = (a < cfg.empty_alpha) | (surface & (zi < d * (1 - cfg.margin)))
        v.seen[inside] += 1
        v.visible[inside[surface & (zi <= d * (1 + cfg.margin))]] += 1
        v.empty[inside[free]] += 1
    return v


def carve_pair(a: Gaussians, cams_a: list[Camera], b: Gaussians, cams_b: list[Camera],
               cfg: CarveConfig = CarveConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Keep masks ``[N_a]``, ``[N_b]``. A Gaussian goes when the other field's cameras saw
    its place empty (see the module doc), or when it lies on a surface that the other
    field's cameras see more often than its own: there the other field's copy is kept
    (each region from the capture that saw it best, not two blended copies)."""
    def keep(g, own, own_cams, other, other_cams):
        mine, theirs = votes(g, own, own_cams, cfg), votes(g, other, other_cams, cfg)
        carved = (theirs.seen > 0) & (theirs.empty >= cfg.min_empty * np.maximum(theirs.seen, 1))
        return ~carved & (theirs.visible <= mine.visible)

    return keep(a, a, cams_a, b, cams_b), keep(b, b, cams_b, a, cams_a)


def camera_in_target(cam: Camera, target_from_source: np.ndarray) -> Camera:
    """A source-frame camera in the target frame (the similarity's scale folded out of the
    pose, which projection does not see): cam_from_target = s · cam_from_source · T⁻¹."""
    from dataclasses import replace

    M = change_world(cam.cam_from_world, target_from_source)
    s = float(np.cbrt(np.linalg.det(target_from_source[:3, :3])))
    M[:3] *= s
    return replace(cam, cam_from_world=M)
