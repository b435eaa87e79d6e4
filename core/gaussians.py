"""Gaussians as plain arrays (numpy only), the exchange type of the file formats.

Parameters are stored as the 3DGS reference optimises them: log-scales, opacity logits,
unnormalised wxyz quaternions, SH coefficients with DC first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SH_C0 = 0.28209479177387814  # Y_0^0, the DC basis function


def sh_degree_from_count(k: int) -> int | None:
    """SH degree whose (degree + 1)² coefficients equal ``k``; None if no degree 0–3 fits."""
    for d in range(4):
        if (d + 1) ** 2 == k:
            return d
    return None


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
