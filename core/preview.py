"""The numpy side of the viewport preview: GPU buffer packing, depth order, view colours.

The add-on's GLSL shader (``addon/preview.py``) does per splat what
``core.splat.project`` does: Σ_2D = J W Σ Wᵀ Jᵀ + 0.3·I at the view-space mean, a quad
over the 3σ box, α = min(0.99, o·exp(−½ dᵀ Σ_2D⁻¹ d)) per fragment, blended back to front.
Here is what it reads:

- ``pack_static``: 3 RGBA32F texels a splat — (mean xyz, opacity), (Σxx, Σxy, Σxz, 0),
  (Σyy, Σyz, Σzz, 0) — in the object's frame, built once per object (and on edit).
- ``view_colors``: RGB (SH of a chosen degree along the camera → mean direction, + 0.5,
  clamped at 0 as the rasterizer does), rebuilt when the view moves and SH degree > 0.
- ``depth_order``: the splats back to front (ascending OpenCV depth reversed), on view change.
- ``intrinsics_from_projection``: pixel focal lengths and principal point of an OpenGL
  projection matrix (Blender's ``window_matrix``), so the shader's Jacobian is the
  rasterizer's.

numpy only: the add-on imports this inside Blender.
"""

from __future__ import annotations

import numpy as np

from .gaussians import SH_C0, Gaussians, sh_basis

TEXELS_PER_SPLAT = 3
TEXTURE_WIDTH = 4096  # texels a row; splat i's texel j is at k = 3 i + j → (k mod W, k div W)

# OpenCV camera (x right, y down, z forward) from OpenGL view space (x right, y up, z back).
CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def covariance_entries(g: Gaussians, size_scale: float = 1.0) -> np.ndarray:
    """``[N, 6]`` float32 (Σxx, Σxy, Σxz, Σyy, Σyz, Σzz) of Σ = R S² Rᵀ, S scaled by
    ``size_scale`` — column-wise float32 arithmetic (1M splats in a fraction of a second)."""
    q = g.quats.astype(np.float32)
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-30)
    w, x, y, z = q.T
    s = np.exp(g.log_scales.astype(np.float32)) * np.float32(size_scale)
    # M = R · S, row by row: R's rows times the scales
    m = [(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))]
    m = [[r[k] * s[:, k] for k in range(3)] for r in m]
    dot = lambda a, b: a[0] * b[0] + a[1] * b[1] + a[2] * b[2]  # noqa: E731
    return np.stack([dot(m[0], m[0]), dot(m[0], m[1]), dot(m[0], m[2]), dot(m[1], m[1]), dot(m[1], m[2]),
                     dot(m[2], m[2])], axis=1)


def pack_static(g: Gaussians, size_scale: float = 1.0) -> np.ndarray:
    """``[rows, TEXTURE_WIDTH, 4]`` float32 texture of 3 texels a splat (see module docstring);
    ``size_scale`` multiplies every standard deviation (the preview's splat-size option)."""
    n = len(g)
    rows = max(1, -(-TEXELS_PER_SPLAT * n // TEXTURE_WIDTH))
    out = np.zeros((rows * TEXTURE_WIDTH, 4), np.float32)
    texels = out[: TEXELS_PER_SPLAT * n].reshape(n, TEXELS_PER_SPLAT, 4)
    texels[:, 0, :3] = g.means
    texels[:, 0, 3] = 1.0 / (1.0 + np.exp(-g.opacity_logits.astype(np.float32)))
    cov = covariance_entries(g, size_scale)
    texels[:, 1, :3] = cov[:, 0:3]
    texels[:, 2, :3] = cov[:, 3:6]
    return out.reshape(rows, TEXTURE_WIDTH, 4)


def _rows(texels: np.ndarray) -> np.ndarray:
    """Texels ``[K, 4]`` padded to whole rows of ``TEXTURE_WIDTH``: ``[rows, W, 4]``."""
    rows = max(1, -(-len(texels) // TEXTURE_WIDTH))
    out = np.zeros((rows * TEXTURE_WIDTH, 4), np.float32)
    out[: len(texels)] = texels
    return out.reshape(rows, TEXTURE_WIDTH, 4)


def camera_center(view_from_object: np.ndarray) -> np.ndarray:
    """``[3]`` the eye in the object's frame, from a rigid (or similarity) view matrix."""
    return np.linalg.inv(np.asarray(view_from_object, np.float64))[:3, 3]


def view_colors(g: Gaussians, eye: np.ndarray, degree: int) -> np.ndarray:
    """``[rows, W, 4]`` texture, one texel a splat: RGB along ``mean − eye`` with SH bands up to
    ``degree`` (capped at the field's), + 0.5, clamped at 0; A = 1."""
    degree = min(int(degree), g.sh_degree)
    k = (degree + 1) ** 2
    if degree == 0:
        rgb = 0.5 + SH_C0 * g.sh[:, 0].astype(np.float64)
    else:
        d = g.means.astype(np.float64) - np.asarray(eye, np.float64)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)
        rgb = 0.5 + np.einsum("nk,nkc->nc", sh_basis(degree, d), g.sh[:, :k].astype(np.float64))
    out = np.ones((len(g), 4), np.float32)
    out[:, :3] = np.maximum(rgb, 0.0)
    return _rows(out)


def depth_order(means: np.ndarray, view_from_object: np.ndarray) -> np.ndarray:
    """``[N]`` indices back to front: by decreasing view-space depth (−z of OpenGL view space)."""
    V = np.asarray(view_from_object, np.float64)
    z = means.astype(np.float64) @ V[2, :3] + V[2, 3]  # OpenGL: the camera looks along −z
    return np.argsort(z).astype(np.int32)  # most negative z = farthest first (ties: any order)


def quad_indices(order: np.ndarray) -> np.ndarray:
    """``[2M, 3]`` int32 triangles: two a splat (vertices 4 i … 4 i + 3), in ``order``."""
    quad = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    return (4 * order.astype(np.int32)[:, None, None] + quad[None]).reshape(-1, 3)


def intrinsics_from_projection(P: np.ndarray, width: int, height: int) -> tuple[np.ndarray, bool]:
    """``((fx, fy, cx, cy), perspective)`` in pixels (top-left origin, y down) of the OpenGL
    projection ``P [4, 4]`` for a ``width × height`` viewport. Perspective: u = fx X/Z + cx
    in OpenCV camera coordinates; orthographic: u = fx X + cx."""
    P = np.asarray(P, np.float64)
    fx, fy = P[0, 0] * width / 2, P[1, 1] * height / 2
    if P[3, 3] == 0:  # perspective: w = −z
        return np.array([fx, fy, (1 - P[0, 2]) * width / 2, (1 + P[1, 2]) * height / 2]), True
    return np.array([fx, fy, (1 + P[0, 3]) * width / 2, (1 - P[1, 3]) * height / 2]), False


def projection_from_intrinsics(K: np.ndarray, width: int, height: int, near: float = 0.01,
                               far: float = 1000.0) -> np.ndarray:
    """The OpenGL projection ``[4, 4]`` of a pinhole camera ``K [3, 3]`` (pixels, top-left
    origin): the inverse of ``intrinsics_from_projection``."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P = np.zeros((4, 4))
    P[0, 0], P[0, 2] = 2 * fx / width, 1 - 2 * cx / width
    P[1, 1], P[1, 2] = 2 * fy / height, 2 * cy / height - 1
    P[2, 2], P[2, 3] = -(far + near) / (far - near), -2 * far * near / (far - near)
    P[3, 2] = -1
    return P


def subsample(n: int, fraction: float, seed: int = 0) -> np.ndarray:
    """Sorted indices of ``fraction`` of ``n`` splats (the preview's density option), fixed by ``seed``."""
    if fraction >= 1:
        return np.arange(n)
    m = max(1, int(round(n * fraction)))
    return np.sort(np.random.default_rng(seed).permutation(n)[:m])
