"""Camera corrections optimised with the Gaussians (BARF-style pose refinement).

Each training camera ``c`` carries a zero-initialised increment δ_c = (ω, ν) ∈ se(3) in
its own camera frame: ``cam_from_world_c ← exp(δ_c) · cam_from_world_c⁰`` with ω the
rotation vector (radians) and ν the translation in units of the scene extent. Rotation
and translation have their own Adam groups and learning rates, each with a linear
warm-up and an exponential decay; an optional shared focal-length correction scales
fx, fy by exp(φ). Each camera's parameters are separate tensors, so a step updates only
the camera rendered in it (Adam skips parameters without a gradient).

Gauge: the photometric loss is blind to a similarity applied to every camera and the
Gaussians together. Tessera keeps **the initial cameras' frame**: ``gauge_to_initial``
finds the Sim3 (Umeyama on camera centres) that takes the refined centres back onto the
initial ones and applies it to the refined cameras and the Gaussians. When the initial
cameras are position priors (GPS), that is the priors' frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..config import field


@dataclass
class PoseConfig:
    """Camera-pose refinement during training (``--refine-poses``)."""

    lr_rot: float = field(1e-2, "initial rotation lr (radians per step, Adam)", ge=0)
    lr_trans: float = field(1e-2, "initial translation lr (× scene extent)", ge=0)
    lr_final: float = field(0.01, "lrs decay exponentially to this fraction by the last step", gt=0, le=1)
    warmup: int = field(100, "steps of linear lr warm-up from 0", ge=0)
    focal: bool = field(False, "also refine one focal-length scale shared by all cameras")
    lr_focal: float = field(1e-3, "lr of the log focal-length scale", ge=0)
    blur_steps: int = field(0, "coarse to fine: render and photo blurred over the first steps (0: off)", ge=0)
    blur_sigma: float = field(4.0, "coarse to fine: initial blur, pixels (decays linearly to 0)", ge=0)
    sh_hold: int = field(0, "SH degree held at 0 for the first steps while the poses settle", ge=0)
    sweeps: int = field(0, "pose sweeps: this many times, evenly spread before densification stops, "
                        "every training camera is fitted alone with the Gaussians frozen", ge=0)
    sweep_steps: int = field(50, "Adam steps per camera in a sweep", ge=1)


def hat(w: Tensor) -> Tensor:
    """Skew matrices ``[..., 3, 3]`` of vectors ``[..., 3]``: hat(w) @ x = w × x."""
    z = torch.zeros_like(w[..., 0])
    return torch.stack([z, -w[..., 2], w[..., 1], w[..., 2], z, -w[..., 0], -w[..., 1], w[..., 0], z],
                       -1).reshape(w.shape[:-1] + (3, 3))


def se3_exp(delta: Tensor) -> Tensor:
    """``[..., 4, 4]`` rigid transforms exp(δ) of twists ``delta [..., 6]`` = (ω, ν): rotation
    by Rodrigues, translation V(ω) ν. Differentiable, Taylor-safe at δ = 0."""
    if delta.shape[-1] != 6:
        raise ValueError(f"{delta.shape=}, expected (..., 6)")
    w, v = delta[..., :3], delta[..., 3:]
    th2 = (w * w).sum(-1)[..., None, None]
    small = th2 < 1e-8
    th = torch.sqrt(torch.where(small, torch.ones_like(th2), th2))
    a = torch.where(small, 1 - th2 / 6, torch.sin(th) / th)
    b = torch.where(small, 0.5 - th2 / 24, (1 - torch.cos(th)) / th ** 2)
    c = torch.where(small, 1.0 / 6 - th2 / 120, (th - torch.sin(th)) / th ** 3)
    W = hat(w)
    W2 = W @ W
    eye = torch.eye(3, dtype=delta.dtype, device=delta.device).expand(W.shape)
    R = eye + a * W + b * W2
    t = ((eye + b * W + c * W2) @ v[..., None])[..., 0]
    out = torch.zeros(delta.shape[:-1] + (4, 4), dtype=delta.dtype, device=delta.device)
    out[..., :3, :3], out[..., :3, 3], out[..., 3, 3] = R, t, 1.0
    return out


class CameraPoses:
    """Per-camera se(3) corrections (and an optional focal scale) with their own Adam."""

    def __init__(self, n_cameras: int, cfg: PoseConfig, extent: float, total_steps: int, device=None):
        if n_cameras < 2:
            raise ValueError(f"pose refinement needs at least 2 training views, got {n_cameras}")
        self.cfg, self.extent, self.total = cfg, float(extent), max(int(total_steps), 1)
        zeros = lambda: torch.nn.Parameter(torch.zeros(3, device=device))  # noqa: E731
        self.rot = [zeros() for _ in range(n_cameras)]
        self.trans = [zeros() for _ in range(n_cameras)]
        self.log_focal = torch.nn.Parameter(torch.zeros((), device=device))
        groups = [dict(params=self.rot, lr=cfg.lr_rot, name="rot"),
                  dict(params=self.trans, lr=cfg.lr_trans, name="trans")]
        if cfg.focal:
            groups.append(dict(params=[self.log_focal], lr=cfg.lr_focal, name="focal"))
        self.optimizer = torch.optim.Adam(groups, eps=1e-15, foreach=False)
        self.base_lrs = [g["lr"] for g in groups]

    def __len__(self) -> int:
        return len(self.rot)

    def delta(self, i: int) -> Tensor:
        """δ_i ``[6]`` with the translation in world units."""
        return torch.cat([self.rot[i], self.trans[i] * self.extent])

    def camera(self, i: int, K: Tensor, cam_from_world: Tensor) -> tuple[Tensor, Tensor]:
        """Corrected ``K [3, 3]`` and ``cam_from_world [4, 4]`` of training camera ``i``."""
        V = se3_exp(self.delta(i).to(cam_from_world.dtype)) @ cam_from_world
        if self.cfg.focal:
            s = torch.exp(self.log_focal).to(K.dtype)
            K = torch.stack([K[0] * torch.stack([s, torch.ones_like(s), torch.ones_like(s)]),
                             K[1] * torch.stack([torch.ones_like(s), s, torch.ones_like(s)]), K[2]])
        return K, V

    def lr_scale(self, step: int) -> float:
        """Linear warm-up over ``warmup`` steps, then exponential decay to ``lr_final``."""
        warm = min(1.0, (step + 1) / self.cfg.warmup) if self.cfg.warmup > 0 else 1.0
        t = min(step / self.total, 1.0)
        return warm * math.exp(t * math.log(self.cfg.lr_final))

    def step(self, step: int) -> None:
        scale = self.lr_scale(step)
        for g, lr in zip(self.optimizer.param_groups, self.base_lrs):
            g["lr"] = lr * scale
        self.optimizer.step()

    @torch.no_grad()
    def refined(self, cameras_from_world: np.ndarray) -> np.ndarray:
        """Corrected ``[C, 4, 4]`` of the initial ``cameras_from_world [C, 4, 4]`` (float64)."""
        deltas = torch.stack([self.delta(i) for i in range(len(self))]).double().cpu()
        return se3_exp(deltas).numpy() @ cameras_from_world

    def focal_scale(self) -> float:
        return float(torch.exp(self.log_focal)) if self.cfg.focal else 1.0

    def state_dict(self) -> dict:
        return dict(rot=torch.stack([p.data for p in self.rot]), trans=torch.stack([p.data for p in self.trans]),
                    log_focal=self.log_focal.data, optimizer=self.optimizer.state_dict())

    def load_state_dict(self, state: dict) -> None:
        for p, v in zip(self.rot, state["rot"]):
            p.data.copy_(v)
        for p, v in zip(self.trans, state["trans"]):
            p.data.copy_(v)
        self.log_focal.data.copy_(state["log_focal"])
        self.optimizer.load_state_dict(state["optimizer"])


def blur(image: Tensor, sigma: float) -> Tensor:
    """``image [H, W, 3]`` blurred by a separable Gaussian of ``sigma`` pixels (differentiable)."""
    if sigma <= 0.25:
        return image
    r = max(1, int(math.ceil(3 * sigma)))
    x = torch.arange(-r, r + 1, dtype=image.dtype, device=image.device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = k / k.sum()
    img = image.permute(2, 0, 1)[:, None]  # [3, 1, H, W]
    img = torch.nn.functional.pad(img, (r, r, r, r), mode="replicate")
    img = torch.nn.functional.conv2d(img, k.view(1, 1, 1, -1))
    img = torch.nn.functional.conv2d(img, k.view(1, 1, -1, 1))
    return img[:, 0].permute(1, 2, 0)


def gauge_to_initial(refined: np.ndarray, initial: np.ndarray):
    """``(cams [C, 4, 4], initial_from_refined [4, 4])``: the refined ``cam_from_world``
    expressed in the initial cameras' frame, by the Sim3 (Umeyama on centres) that best takes
    the refined centres onto the initial ones. Apply the same matrix to the Gaussians."""
    from ..sfm.align import umeyama

    c_ref = np.linalg.inv(refined)[:, :3, 3]
    c_init = np.linalg.inv(initial)[:, :3, 3]
    sim = umeyama(c_ref, c_init, with_scale=True)
    S = sim.matrix()
    cams = refined @ np.linalg.inv(S)
    cams[:, :3, :] *= sim.scale  # back to a rigid cam_from_world
    return cams, S


def pose_corrections(refined: np.ndarray, initial: np.ndarray, extent: float) -> dict:
    """Per-camera rotation (degrees) and centre change (world units, % of extent)."""
    rel = refined[:, :3, :3] @ np.swapaxes(initial[:, :3, :3], 1, 2)
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
    moved = np.linalg.norm(np.linalg.inv(refined)[:, :3, 3] - np.linalg.inv(initial)[:, :3, 3], axis=1)
    return dict(rotation_deg=np.rad2deg(np.arccos(cos)).tolist(), center=moved.tolist(),
                center_pct_extent=(100 * moved / extent).tolist())


def perturb(cam_from_world: np.ndarray, rotation_deg: float, translation: float, seed: int = 0,
            protocol: str = "fixed") -> np.ndarray:
    """Noisy copies of ``cam_from_world [C, 4, 4]`` (benchmarks and tests).

    ``fixed``: each camera rotated by exactly ``rotation_deg`` about a random axis and moved
    by exactly ``translation`` (world units) in a random direction. ``barf``: BARF's
    protocol, δ ~ N(0, σ²) per se(3) component with σ = ``rotation_deg`` in radians (0.15 in
    BARF) for ω and ``translation`` for ν, then cam_from_world ← exp(δ) · cam_from_world."""
    rng = np.random.default_rng(seed)
    n = len(cam_from_world)
    if protocol == "barf":
        delta = np.concatenate([rng.normal(0, rotation_deg, (n, 3)), rng.normal(0, translation, (n, 3))], 1)
    else:
        axis = rng.normal(size=(n, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        move = rng.normal(size=(n, 3))
        move /= np.linalg.norm(move, axis=1, keepdims=True)
        delta = np.concatenate([axis * np.deg2rad(rotation_deg), np.zeros((n, 3))], 1)
    out = se3_exp(torch.from_numpy(delta)).numpy() @ cam_from_world
    if protocol != "barf":  # move the centre by exactly ``translation``
        world_from_cam = np.linalg.inv(out)
        world_from_cam[:, :3, 3] += translation * move
        out = np.linalg.inv(world_from_cam)
    return out


def fit_increment(rot: Tensor, trans: Tensor, camera, render, target: Tensor, steps: int,
                  lr_rot: float = 3e-3, lr_trans: float = 3e-3, loss=None) -> float:
    """Optimise one camera's increment (``rot [3]``, ``trans [3]`` leaves, changed in place)
    with the scene frozen; ``camera() -> (K, cam_from_world)`` builds the corrected camera from
    them, ``render(K, cam_from_world) -> rgb [H, W, 3]``. Keeps the best iterate; returns its loss."""
    from .loss import photometric_loss

    loss = loss or (lambda a, b: photometric_loss(a, b, 0.2))
    opt = torch.optim.Adam([dict(params=[rot], lr=lr_rot), dict(params=[trans], lr=lr_trans)], eps=1e-15)
    best, best_x = math.inf, (rot.detach().clone(), trans.detach().clone())
    for k in range(steps + 1):
        value = loss(render(*camera()), target)
        if value.item() < best:
            best, best_x = value.item(), (rot.detach().clone(), trans.detach().clone())
        if k == steps:
            break
        opt.zero_grad()
        value.backward()
        for g, lr in zip(opt.param_groups, (lr_rot, lr_trans)):
            g["lr"] = lr * (0.1 ** (k / steps))
        opt.step()
    with torch.no_grad():
        rot.copy_(best_x[0])
        trans.copy_(best_x[1])
    return best


def fit_pose(render, K: Tensor, cam_from_world: Tensor, target: Tensor, steps: int, extent: float,
             lr_rot: float = 3e-3, lr_trans: float = 3e-3) -> Tensor:
    """Test-time pose (BARF's protocol): the scene frozen, one camera's increment optimised
    from ``cam_from_world``; returns the fitted ``cam_from_world [4, 4]``."""
    rot = torch.zeros(3, dtype=cam_from_world.dtype, requires_grad=True)
    trans = torch.zeros(3, dtype=cam_from_world.dtype, requires_grad=True)
    camera = lambda: (K, se3_exp(torch.cat([rot, trans * extent])) @ cam_from_world)  # noqa: E731
    fit_increment(rot, trans, camera, render, target, steps, lr_rot, lr_trans)
    with torch.no_grad():
        return camera()[1]
