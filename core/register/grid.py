"""A Gaussian field sampled on a voxel grid: density and view-averaged colour.

density(x) = Σ_i o_i exp(-½ (x - μ_i)ᵀ Σ_i⁻¹ (x - μ_i)), Σ_i = R_i S_i² R_iᵀ, at voxel
centres ``lo + (index + 0.5) · voxel``; each Gaussian contributes inside its 3σ box (the
axis-aligned box of the 3σ ellipsoid, at most ``MAX_REACH`` voxels from its centre).
The colour grid is the density-weighted mean of the Gaussians' view-averaged colours: the
SH bands above 0 integrate to zero over the sphere, so the average over view directions
is the DC colour 0.5 + C0·DC (clamped to [0, 1]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..gaussians import Gaussians, rotation_from_quat
from ..splat.jit import njit

MAX_REACH = 8  # voxels: a bigger Gaussian is cut off there (cleaning removes such blobs first)


@dataclass
class Grid:
    """Density ``[X, Y, Z]`` and colour ``[X, Y, Z, 3]`` at voxel centres."""

    density: np.ndarray
    color: np.ndarray
    lo: np.ndarray  # [3] corner of voxel (0, 0, 0), field frame
    voxel: float  # edge length

    def centres(self, index: np.ndarray) -> np.ndarray:
        """``[N, 3]`` positions of voxel indices ``[N, 3]``."""
        return self.lo + (np.asarray(index) + 0.5) * self.voxel


def covariances(g: Gaussians) -> np.ndarray:
    """``[N, 3, 3]`` world covariances R S² Rᵀ."""
    R = rotation_from_quat(g.quats)
    s2 = np.exp(2.0 * g.log_scales.astype(np.float64))
    return np.einsum("nij,nj,nkj->nik", R, s2, R)


@njit(cache=True)
def _splat(means, inv_cov, reach, opacity, color, lo, voxel, density, csum):
    X, Y, Z = density.shape
    for n in range(means.shape[0]):
        c = (means[n] - lo) / voxel - 0.5  # continuous voxel index of the mean
        r = np.minimum(reach[n] / voxel, MAX_REACH)
        i0, i1 = max(int(np.ceil(c[0] - r[0])), 0), min(int(np.floor(c[0] + r[0])), X - 1)
        j0, j1 = max(int(np.ceil(c[1] - r[1])), 0), min(int(np.floor(c[1] + r[1])), Y - 1)
        k0, k1 = max(int(np.ceil(c[2] - r[2])), 0), min(int(np.floor(c[2] + r[2])), Z - 1)
        A = inv_cov[n]
        for i in range(i0, i1 + 1):
            dx = lo[0] + (i + 0.5) * voxel - means[n, 0]
            for j in range(j0, j1 + 1):
                dy = lo[1] + (j + 0.5) * voxel - means[n, 1]
                for k in range(k0, k1 + 1):
                    dz = lo[2] + (k + 0.5) * voxel - means[n, 2]
                    q = (A[0, 0] * dx * dx + A[1, 1] * dy * dy + A[2, 2] * dz * dz
                         + 2.0 * (A[0, 1] * dx * dy + A[0, 2] * dx * dz + A[1, 2] * dy * dz))
                    w = opacity[n] * np.exp(-0.5 * q)
                    density[i, j, k] += w
                    for ch in range(3):
                        csum[i, j, k, ch] += w * color[n, ch]


def sample_grid(g: Gaussians, lo: np.ndarray, hi: np.ndarray, resolution: int) -> Grid:
    """The field ``g`` on a grid over the box ``lo``–``hi`` whose longest side has
    ``resolution`` voxels (cubic voxels)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    voxel = float((hi - lo).max()) / resolution
    shape = tuple(int(x) for x in np.maximum(np.ceil((hi - lo) / voxel - 1e-9), 1))
    cov = covariances(g)
    density = np.zeros(shape)
    csum = np.zeros(shape + (3,))
    color = np.clip(g.base_colors.astype(np.float64), 0.0, 1.0)
    reach = 3.0 * np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    _splat(g.means.astype(np.float64), np.linalg.inv(cov), reach, g.opacities.astype(np.float64),
           color, lo, voxel, density, csum)
    mean_color = np.divide(csum, density[..., None], out=np.zeros_like(csum), where=density[..., None] > 0)
    return Grid(density, mean_color, lo, voxel)
