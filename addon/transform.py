"""Gaussians under a similarity transform (numpy only; candidates for ``core/gaussians.py``).

Quaternions are wxyz (docs/conventions.md). An object's ``matrix_world`` is
``world_from_object [4, 4]``; Gaussians stored in a Blender object are in object space.
"""

from __future__ import annotations

import numpy as np

from ..core.gaussians import Gaussians


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of wxyz quaternions ``[..., 4]`` (rotation b, then a)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_from_rotation(R: np.ndarray) -> np.ndarray:
    """Unit wxyz quaternion ``[4]`` of a rotation matrix ``R [3, 3]`` (Shepperd's method)."""
    m = np.asarray(R, dtype=np.float64)
    t = np.trace(m)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = np.zeros(4)
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q)


def split_similarity(world_from_object: np.ndarray) -> tuple[np.ndarray, float, bool]:
    """Rotation ``R [3, 3]``, uniform scale ``s`` and whether the 3×3 part is uniform (s·R)."""
    A = np.asarray(world_from_object, dtype=np.float64)[:3, :3]
    axes = np.linalg.norm(A, axis=0)  # scale along each object axis
    s = float(np.cbrt(abs(np.linalg.det(A))))
    R = A / axes
    if np.linalg.det(R) < 0:  # a mirror cannot be a rotation of the splats
        return R, s, False
    uniform = bool(np.allclose(axes, s, rtol=1e-4) and np.allclose(R.T @ R, np.eye(3), atol=1e-4))
    return R, s, uniform


def transform_gaussians(g: Gaussians, world_from_object: np.ndarray) -> tuple[Gaussians, bool]:
    """``g`` (object space) in world space; False when the transform is not a similarity.

    Means go through the full matrix; rotations are pre-multiplied by the matrix's
    rotation, log-scales offset by the log of its uniform scale (the cube root of its
    determinant when the scale is not uniform, which is then an approximation).
    """
    T = np.asarray(world_from_object, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{T.shape=}, expected (4, 4)")
    R, s, exact = split_similarity(T)
    means = g.means.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    quats = quat_multiply(quat_from_rotation(R)[None], g.quats.astype(np.float64))
    log_scales = g.log_scales + np.float32(np.log(s))
    return Gaussians(means.astype(np.float32), quats.astype(np.float32), log_scales.astype(np.float32),
                     g.opacity_logits.copy(), g.sh.copy()), exact
