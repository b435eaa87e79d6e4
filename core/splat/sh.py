"""Real spherical harmonics up to degree 3, with the 3DGS reference's constants and signs."""

from __future__ import annotations

import torch
from torch import Tensor

from ..gaussians import SH_C0 as C0, SH_C1 as C1, SH_C2 as C2, SH_C3 as C3  # one set of constants

def sh_basis(degree: int, dirs: Tensor) -> Tensor:
    """SH basis functions at unit directions ``dirs [..., 3]`` → ``[..., (degree + 1)²]``."""
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, C0)]
    if degree >= 1:
        out += [-C1 * y, C1 * z, -C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [C2[0] * xy, C2[1] * yz, C2[2] * (2 * zz - xx - yy), C2[3] * xz, C2[4] * (xx - yy)]
    if degree >= 3:
        out += [
            C3[0] * y * (3 * xx - yy),
            C3[1] * xy * z,
            C3[2] * y * (4 * zz - xx - yy),
            C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            C3[4] * x * (4 * zz - xx - yy),
            C3[5] * z * (xx - yy),
            C3[6] * x * (xx - 3 * yy),
        ]
    return torch.stack(out, dim=-1)


def sh_to_color(degree: int, dirs: Tensor, coeffs: Tensor) -> Tensor:
    """Colour ``[..., 3]`` of SH ``coeffs [..., K, 3]`` seen along ``dirs [..., 3]``.

    Uses the first ``(degree + 1)²`` coefficients; ``dirs`` need not be normalised.
    Returns the raw SH value; the renderer adds 0.5 and clamps at 0 as the reference does.
    """
    k = (degree + 1) ** 2
    if coeffs.shape[-2] < k:
        raise ValueError(f"{coeffs.shape=}, expected at least {k} coefficients for degree {degree}")
    dirs = torch.nn.functional.normalize(dirs, dim=-1)
    basis = sh_basis(degree, dirs)  # [..., k]
    return (basis[..., None] * coeffs[..., :k, :]).sum(dim=-2)
