"""Gaussians as plain arrays (numpy only), the exchange type of the file formats.

Parameters are stored as the 3DGS reference optimises them: log-scales, opacity logits,
unnormalised wxyz quaternions, SH coefficients with DC first. ``Gaussians.transformed``
moves them by a similarity ``world_from_object [4, 4]``, SH colour included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SH_C0 = 0.28209479177387814  # Y_0^0, the DC basis function
# The rest of the real SH basis with the 3DGS reference's constants and signs (core/splat/sh.py,
# the torch basis, imports them from here); ``sh_basis`` here is its numpy twin, tested against it.
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
         0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def sh_degree_from_count(k: int) -> int | None:
    """SH degree whose (degree + 1)² coefficients equal ``k``; None if no degree 0–3 fits."""
    for d in range(4):
        if (d + 1) ** 2 == k:
            return d
    return None


def sh_basis(degree: int, dirs: np.ndarray) -> np.ndarray:
    """Real SH basis at unit directions ``dirs [..., 3]`` → ``[..., (degree + 1)²]`` (3DGS signs)."""
    x, y, z = np.moveaxis(np.asarray(dirs, dtype=np.float64), -1, 0)
    out = [np.full_like(x, SH_C0)]
    if degree >= 1:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        c = SH_C2
        out += [c[0] * xy, c[1] * yz, c[2] * (2 * zz - xx - yy), c[3] * xz, c[4] * (xx - yy)]
    if degree >= 3:
        c = SH_C3
        out += [c[0] * y * (3 * xx - yy), c[1] * xy * z, c[2] * y * (4 * zz - xx - yy),
                c[3] * z * (2 * zz - 3 * xx - 3 * yy), c[4] * x * (4 * zz - xx - yy),
                c[5] * z * (xx - yy), c[6] * x * (xx - 3 * yy)]
    return np.stack(out, axis=-1)


def _fibonacci_sphere(n: int) -> np.ndarray:
    """``[n, 3]`` unit directions spread evenly over the sphere (generic for every SH band)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


_SH_SAMPLES = _fibonacci_sphere(32)  # ≥ 2l + 1 = 7 directions for band 3, well conditioned


def sh_rotation(degree: int, R: np.ndarray) -> np.ndarray:
    """``[K, K]`` block-diagonal matrix M (K = (degree + 1)²) with ``Y(R⁻¹ d) = Y(d) M``:
    SH coefficients ``c`` become ``M c``, so the colour along ``d`` after rotating by ``R``
    is the colour along ``R⁻¹ d`` before. Each band l is closed under rotation, so its
    (2l+1)² block, solved from the basis at fixed directions, is exact up to rounding."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"{R.shape=}, expected (3, 3)")
    A = sh_basis(degree, _SH_SAMPLES)  # Y(d_i)
    B = sh_basis(degree, _SH_SAMPLES @ R)  # Y(R⁻¹ d_i): rows d_iᵀ R = (Rᵀ d_i)ᵀ
    M = np.zeros((A.shape[1], A.shape[1]))
    M[0, 0] = 1.0
    for l in range(1, degree + 1):
        b = slice(l * l, (l + 1) ** 2)
        M[b, b] = np.linalg.lstsq(A[:, b], B[:, b], rcond=None)[0]
    return M


def rotate_sh(sh: np.ndarray, R: np.ndarray) -> np.ndarray:
    """SH coefficients ``sh [N, K, 3]`` of Gaussians rotated by ``R [3, 3]`` (same dtype)."""
    M = sh_rotation(sh_degree_from_count(sh.shape[1]), R)
    return np.einsum("ij,njc->nic", M, sh.astype(np.float64)).astype(sh.dtype)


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


def rotation_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` of wxyz quaternions ``q [..., 4]`` (any norm)."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
                    axis=-1).reshape(q.shape[:-1] + (3, 3))


def split_similarity(world_from_object: np.ndarray) -> tuple[np.ndarray, float, bool]:
    """Rotation ``R [3, 3]``, uniform scale ``s`` and whether the 3×3 part is exactly s·R.

    When it is not (non-uniform scale, shear, mirror), ``R`` is the matrix with unit columns
    and ``s`` the cube root of the determinant's magnitude: an approximation.
    """
    A = np.asarray(world_from_object, dtype=np.float64)[:3, :3]
    axes = np.linalg.norm(A, axis=0)  # scale along each object axis
    s = float(np.cbrt(abs(np.linalg.det(A))))
    R = A / axes
    if np.linalg.det(R) < 0:  # a mirror cannot be a rotation of the splats
        return R, s, False
    uniform = bool(np.allclose(axes, s, rtol=1e-4) and np.allclose(R.T @ R, np.eye(3), atol=1e-4))
    return R, s, uniform


@dataclass
class Gaussians:
    """N Gaussians with SH colour of degree 0–3."""

    means: np.ndarray  # [N, 3] world positions
    quats: np.ndarray  # [N, 4] rotation, wxyz, not necessarily normalised
    log_scales: np.ndarray  # [N, 3] natural log of the standard deviations
    opacity_logits: np.ndarray  # [N] logit of opacity
    sh: np.ndarray  # [N, K, 3] SH coefficients, K = (degree + 1)², sh[:, 0] is DC

    def __post_init__(self):
        n = self.means.shape[0] if self.means.ndim == 2 else -1
        for name, shape in [
            ("means", (n, 3)),
            ("quats", (n, 4)),
            ("log_scales", (n, 3)),
            ("opacity_logits", (n,)),
        ]:
            a = getattr(self, name)
            if a.shape != shape or n < 0:
                raise ValueError(f"{name}.shape={a.shape}, expected {shape} with N={n}")
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3:
            raise ValueError(f"sh.shape={self.sh.shape}, expected (N, K, 3)")
        if sh_degree_from_count(self.sh.shape[1]) is None:
            raise ValueError(f"sh.shape={self.sh.shape}: K must be 1, 4, 9 or 16")

    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def sh_degree(self) -> int:
        return sh_degree_from_count(self.sh.shape[1])

    @property
    def opacities(self) -> np.ndarray:
        """[N] opacity in (0, 1)."""
        return 1.0 / (1.0 + np.exp(-self.opacity_logits))

    @property
    def scales(self) -> np.ndarray:
        """[N, 3] standard deviations."""
        return np.exp(self.log_scales)

    @property
    def base_colors(self) -> np.ndarray:
        """[N, 3] view-independent RGB from the DC term (0.5 + C0·DC, not clamped)."""
        return 0.5 + SH_C0 * self.sh[:, 0]

    def transformed(self, world_from_object: np.ndarray, approximate: bool = False) -> "Gaussians":
        """These Gaussians moved by the similarity ``world_from_object [4, 4]`` (s·R, t).

        Means go through the matrix, rotations are pre-multiplied by R, log-scales shifted
        by log(s), SH bands 1–3 rotated (colour along d afterwards = colour along R⁻¹d
        before). A matrix that is not s·R (non-uniform scale, shear, mirror) raises
        ``ValueError`` unless ``approximate``: then R and s are those of ``split_similarity``.
        """
        T = np.asarray(world_from_object, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"{T.shape=}, expected (4, 4)")
        R, s, exact = split_similarity(T)
        if not exact and not approximate:
            raise ValueError("world_from_object is not a rotation × uniform scale + translation "
                             f"(column scales {np.linalg.norm(T[:3, :3], axis=0).round(6).tolist()}, "
                             f"det {np.linalg.det(T[:3, :3]):.6g}); pass approximate=True to approximate")
        q = quat_from_rotation(R)
        means = self.means.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        quats = quat_multiply(q[None], self.quats.astype(np.float64))
        sh = rotate_sh(self.sh, rotation_from_quat(q)) if self.sh.shape[1] > 1 else self.sh.copy()
        return Gaussians(means.astype(self.means.dtype), quats.astype(self.quats.dtype),
                         (self.log_scales + np.log(s)).astype(self.log_scales.dtype),
                         self.opacity_logits.copy(), sh)

    def subset(self, idx) -> "Gaussians":
        return Gaussians(self.means[idx], self.quats[idx], self.log_scales[idx],
                         self.opacity_logits[idx], self.sh[idx])

    @staticmethod
    def random(n: int, sh_degree: int = 0, seed: int = 0, extent: float = 1.0) -> "Gaussians":
        """Random Gaussians for tests and benchmarks, deterministic by ``seed``."""
        rng = np.random.default_rng(seed)
        k = (sh_degree + 1) ** 2
        return Gaussians(
            means=rng.uniform(-extent, extent, (n, 3)).astype(np.float32),
            quats=rng.normal(size=(n, 4)).astype(np.float32),
            log_scales=rng.uniform(-4, -1, (n, 3)).astype(np.float32) + np.log(extent),
            opacity_logits=rng.normal(size=n).astype(np.float32),
            sh=(rng.normal(size=(n, k, 3)) * 0.5).astype(np.float32),
        )
