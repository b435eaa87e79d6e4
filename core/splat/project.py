"""EWA projection of 3D Gaussians to screen space (the 3DGS reference semantics).

Σ = R S Sᵀ Rᵀ (R from the normalised wxyz quaternion, S = diag(exp(log_scales)));
Σ_cam = W Σ Wᵀ with W the rotation of ``cam_from_world``; Σ_2D = J Σ_cam Jᵀ + 0.3·I with J
the perspective Jacobian at the mean (its x/z, y/z clamped to 1.3× the field of view, as
the reference does); conic = Σ_2D⁻¹. Gaussians nearer than ``near`` are culled; the tile
footprint is the axis-aligned box of the ``radius_sigma``·σ ellipse.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

EPS2D = 0.3  # screen-space low-pass filter, pixels²


@dataclass
class Projection:
    means2d: Tensor  # [N, 2] pixel coordinates (top-left corner origin)
    conics: Tensor  # [N, 3] (a, b, c) of the inverse 2D covariance [[a, b], [b, c]]
    depths: Tensor  # [N] camera-space z
    radii: Tensor  # [N, 2] int, half-extent of the footprint in pixels; 0 where culled
    cov2d: Tensor  # [N, 2, 2] screen-space covariance with the low-pass

    @property
    def visible(self) -> Tensor:
        """[N] bool: in front of the camera and overlapping the image."""
        return (self.radii > 0).all(dim=-1)


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Rotation matrices ``[..., 3, 3]`` of wxyz quaternions ``[..., 4]`` (normalised here)."""
    w, x, y, z = torch.nn.functional.normalize(quats, dim=-1).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(quats.shape[:-1] + (3, 3))


def covariance_3d(quats: Tensor, log_scales: Tensor) -> Tensor:
    """World-space covariances ``[N, 3, 3]`` from wxyz quaternions and log-scales."""
    M = quat_to_rotmat(quats) * torch.exp(log_scales)[..., None, :]  # R S
    return M @ M.transpose(-1, -2)


def project(means: Tensor, quats: Tensor, log_scales: Tensor, K: Tensor, cam_from_world: Tensor,
            width: int, height: int, near: float = 0.01, far: float = 1e10,
            radius_sigma: float = 3.0) -> Projection:
    """Project N Gaussians through one pinhole camera. Differentiable in all float inputs."""
    if means.ndim != 2 or means.shape[1] != 3:
        raise ValueError(f"{means.shape=}, expected (N, 3)")
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    p = means @ R.T + t  # [N, 3] camera space
    cov_cam = R @ covariance_3d(quats, log_scales) @ R.T
    tx, ty, tz = p.unbind(-1)
    tz_safe = torch.where(tz > near, tz, torch.ones_like(tz))  # culled: keep the graph finite
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    lim_x = ((width - cx) / fx + 0.3 * tan_x, cx / fx + 0.3 * tan_x)
    lim_y = ((height - cy) / fy + 0.3 * tan_y, cy / fy + 0.3 * tan_y)
    u = tz_safe * torch.clamp(tx / tz_safe, -lim_x[1], lim_x[0])
    v = tz_safe * torch.clamp(ty / tz_safe, -lim_y[1], lim_y[0])
    zero = torch.zeros_like(tz)
    J = torch.stack([fx / tz_safe, zero, -fx * u / tz_safe**2, zero, fy / tz_safe, -fy * v / tz_safe**2],
                    -1).reshape(-1, 2, 3)
    cov2d = J @ cov_cam @ J.transpose(-1, -2) + EPS2D * torch.eye(2, dtype=means.dtype, device=means.device)
    a, b, c = cov2d[:, 0, 0], cov2d[:, 0, 1], cov2d[:, 1, 1]
    det = (a * c - b * b).clamp(min=1e-10)
    conics = torch.stack([c / det, -b / det, a / det], dim=-1)
    means2d = torch.stack([fx * tx / tz_safe + cx, fy * ty / tz_safe + cy], dim=-1)
    radii = _radii(means2d.detach(), cov2d.detach(), tz.detach(), width, height, near, far, radius_sigma)
    return Projection(means2d, conics, tz, radii, cov2d)


def _radii(means2d, cov2d, depths, width, height, near, far, radius_sigma) -> Tensor:
    r = torch.ceil(radius_sigma * torch.sqrt(torch.stack([cov2d[:, 0, 0], cov2d[:, 1, 1]], -1)))
    det = cov2d[:, 0, 0] * cov2d[:, 1, 1] - cov2d[:, 0, 1] ** 2
    ok = (det > 0) & (depths > near) & (depths < far)
    ok &= (means2d[:, 0] + r[:, 0] > 0) & (means2d[:, 0] - r[:, 0] < width)
    ok &= (means2d[:, 1] + r[:, 1] > 0) & (means2d[:, 1] - r[:, 1] < height)
    return torch.where(ok[:, None], r, torch.zeros_like(r)).to(torch.int32)
