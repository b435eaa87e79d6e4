"""Camera corrections optimised with the Gaussians (BARF-style pose refinement).

Each training camera ``c`` carries a zero-initialised increment δ_c = (ω, ν) ∈ se(3) in
its own camera frame: ``cam_from_world_c ← exp(δ_c) · cam_from_world_c⁰`` with ω the
rotation vector (radians) and ν the translation in units of the scene extent.

Two solvers move δ_c when camera c is rendered in a training step:
- ``direct`` (default): one damped Gauss–Newton step of photometric direct alignment
  (``direct_step``), from the render already made for the Gaussians' step: the image
  gradient times each pixel's motion at the rendered depth gives the 6 Jacobian columns,
  so the step costs no extra render and no pose gradient. A second-order step follows the
  narrow valley where a small rotation and a sideways move change the image alike; an Adam
  step (per-parameter scaling) does not, and each camera is visited only steps / C times.
  Early steps blur render and photo (coarse to fine).
- ``adam``: the rasterizer's d loss / d cam_from_world in Adam, rotation and translation in
  their own groups with warm-up and exponential decay; an optional shared focal-length
  correction scales fx, fy by exp(φ). Each camera's parameters are separate tensors, so a
  step updates only the camera rendered in it (Adam skips parameters without a gradient).

``align_camera`` fits one camera to a frozen scene by Levenberg–Marquardt with a
finite-difference Jacobian (pose sweeps, test-time poses).

Gauge: the photometric loss is blind to a similarity applied to every camera and the
Gaussians together. Tessera keeps **the initial cameras' frame**: ``gauge_to_initial``
finds the Sim3 (from the camera centres, with the orientations deciding what the centres
leave free) that takes the refined cameras back onto the initial ones and applies it to the
refined cameras and the Gaussians. When the initial
cameras are position priors (GPS), that is the priors' frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..config import field
from ..errors import TesseraError
from .choices import PoseSolver


@dataclass
class PoseConfig:
    """Camera-pose refinement during training (``--refine-poses``)."""

    solver: PoseSolver = field(PoseSolver.DIRECT, "direct: a Gauss-Newton step per visit from the render's "
                               "image gradient and depth (photometric SLAM's direct alignment); adam: the "
                               "rasterizer's pose gradient in Adam")
    start: int = field(200, "direct: steps before the first pose update (the scene takes shape)", ge=0)
    direct_blur: float = field(2.0, "direct: blur of render and photo at the start, pixels; decays "
                               "linearly to 0 at half the steps", ge=0)
    features: bool = field(False, "direct: align smooth feature maps (a pyramid of the blurred colour and "
                           "gradient magnitudes, DBARF-like) instead of the blurred colour while the "
                           "coarse-to-fine blur is 1 px or more")
    relax: float = field(1.5, "direct: each step × this (over-relaxation against the Gaussians' "
                         "co-adaptation to a wrong pose)", gt=0)
    max_step: float = field(0.02, "direct: the largest change per visit (radians; × extent)", gt=0)
    prior_deg: float = field(0.0, "direct: the initial cameras' expected rotation error, degrees: each "
                             "camera's correction is held to it by a Tikhonov term (0: no prior; pose "
                             "sweeps ignore it)", ge=0)
    prior_pct: float = field(0.0, "direct: the initial cameras' expected centre error, per cent of the scene "
                             "extent (0: no prior on the translation)", ge=0)
    min_alpha: float | None = field(None, "direct: pixels whose rendered alpha is at or below this move no pose "
                                    "(default: 0 when every training photo has alpha, whose background is "
                                    "the render's, else 0.9; blockwise training always 0.9)", ge=0, le=0.99)
    opacity_reset: int = field(500, "opacity resets at least this often while densifying: Gaussians that only "
                               "one wrong view needs are dropped, and the poses converge faster", ge=1)
    lr_rot: float = field(1e-2, "adam: initial rotation lr (radians per step, Adam)", ge=0)
    lr_trans: float = field(1e-2, "adam: initial translation lr (× scene extent)", ge=0)
    lr_final: float = field(0.01, "adam: lrs decay exponentially to this fraction by the last step", gt=0, le=1)
    warmup: int = field(100, "adam: steps of linear lr warm-up from 0", ge=0)
    focal: bool = field(False, "also refine one focal-length scale shared by all cameras (adam solver)")
    lr_focal: float = field(1e-3, "lr of the log focal-length scale", ge=0)
    blur_steps: int = field(0, "coarse to fine: render and photo blurred over the first steps (0: off)", ge=0)
    blur_sigma: float = field(4.0, "coarse to fine: initial blur, pixels (decays linearly to 0)", ge=0)
    sh_hold: int = field(0, "SH degree held at 0 (or at an --init field's own degree) for the first steps "
                            "while the poses settle", ge=0)
    sweeps: int = field(0, "pose sweeps: this many times, evenly spread before densification stops, "
                        "every training camera is fitted alone with the Gaussians frozen", ge=0)
    sweep_iters: int = field(4, "Gauss-Newton iterations per camera and blur level in a sweep", ge=1)
    sweep_blur: str = field("2,0", "blur levels of a sweep, coarse to fine (pixels, comma-separated)")

    def sweep_levels(self) -> list[float]:
        """``sweep_blur`` as numbers; ``TesseraError`` naming the option if it is not."""
        try:
            levels = [float(v) for v in self.sweep_blur.split(",")]
        except ValueError:
            levels = []
        if not levels or any(not math.isfinite(v) or v < 0 for v in levels):
            raise TesseraError(f"--pose-sweep-blur {self.sweep_blur!r}: expected blur levels in pixels, e.g. 2,0")
        return levels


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


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twists ``[..., 6]`` = (ω, ν) of rigid transforms ``T [..., 4, 4]`` (float64), the
    inverse of ``se3_exp`` for rotations below π: ω from the rotation, ν = V(ω)⁻¹ t, with
    V(ω)'s columns the translations ``se3_exp`` gives to (ω, e_k)."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, np.float64)
    lead = T.shape[:-2]
    T = T.reshape(-1, 4, 4)
    w = torch.from_numpy(Rotation.from_matrix(T[:, :3, :3]).as_rotvec())  # [N, 3]
    basis = torch.cat([w[:, None].expand(-1, 3, -1), torch.eye(3, dtype=w.dtype).expand(len(w), 3, 3)], -1)
    V = se3_exp(basis)[..., :3, 3].transpose(1, 2).numpy()  # [N, 3, 3]
    v = np.linalg.solve(V, T[:, :3, 3:])[..., 0]
    return np.concatenate([w.numpy(), v], 1).reshape(lead + (6,))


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
        self.min_alpha = cfg.min_alpha or 0.0  # direct: pixels rendered at or below this alpha move no pose
        self.prior = self.prior_weights()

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

    def direct_update(self, i: int, out, target: Tensor, K: Tensor, step: int) -> None:
        """Camera ``i`` moved by one damped Gauss–Newton step of direct alignment from its
        render ``out`` (rgb, depth, alpha) against ``target`` (``direct_step``)."""
        c = self.cfg
        if step < c.start:
            return
        sigma = c.direct_blur * max(0.0, 1 - step / (0.5 * self.total))
        x = torch.cat([self.rot[i], self.trans[i]]).detach()  # (ω, ν / extent), as ε
        eps = c.relax * direct_step(out.rgb, out.depth, out.alpha, target, K, self.extent, sigma=sigma,
                                    min_alpha=self.min_alpha, features=c.features,
                                    prior=self.prior, x=x).float()
        eps = eps * torch.clamp(c.max_step / eps.abs().max().clamp(min=1e-12), max=1.0)
        with torch.no_grad():
            self.rot[i] += eps[:3].to(self.rot[i].device)
            self.trans[i] += eps[3:].to(self.trans[i].device)

    def prior_weights(self) -> Tensor | None:
        """``[6]`` Tikhonov weights λ = (τ / σ)² of the direct step's prior on x = (ω, ν / extent),
        σ the expected error (``prior_deg`` in radians, ``prior_pct`` / 100) and τ the step's
        Huber threshold (the residual's scale); None without a prior. A component without σ
        gets no weight."""
        c = self.cfg
        if c.prior_deg <= 0 and c.prior_pct <= 0:
            return None
        sig = [math.radians(c.prior_deg)] * 3 + [c.prior_pct / 100] * 3
        return torch.tensor([(HUBER / s) ** 2 if s > 0 else 0.0 for s in sig], dtype=torch.float64)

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
    """``image [H, W, C]`` blurred by a separable Gaussian of ``sigma`` pixels (differentiable)."""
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


# weight of the cameras' orientations against their centres in the gauge's rotation: the
# centres decide it where they spread in 2D or 3D (a ring, a sphere, a grid), the
# orientations only nudge it (lego tier a at 100 px: held-out 26.08 dB against 25.58 dB
# with the centres alone). Cameras along a line (the second spread of their centres below
# ``GAUGE_LINE`` × the first: a strip, a street) leave the roll about it to the orientations.
GAUGE_ORIENTATION_WEIGHT = 0.05
GAUGE_LINE = 0.1


def gauge_to_initial(refined: np.ndarray, initial: np.ndarray):
    """``(cams [C, 4, 4], initial_from_refined [4, 4])``: the refined ``cam_from_world``
    expressed in the initial cameras' frame, by the Sim3 that best takes the refined cameras
    onto the initial ones. Apply the same matrix to the Gaussians.

    The rotation maximises Umeyama's centre term plus ``GAUGE_ORIENTATION_WEIGHT`` × the
    mean agreement of the per-camera rotations R_initᵀ R_ref (a similarity of the world
    turns every camera alike); for cameras on a line, the orientations alone (the centres
    cannot see a turn about the line, and their noise would decide it). Scale and
    translation then fit the centres by least squares."""
    R_ref, R_init = refined[:, :3, :3], initial[:, :3, :3]
    c_ref = np.linalg.inv(refined)[:, :3, 3]
    c_init = np.linalg.inv(initial)[:, :3, 3]
    a, b = c_ref - c_ref.mean(0), c_init - c_init.mean(0)
    M = (np.swapaxes(R_init, 1, 2) @ R_ref).mean(0)
    spread = np.linalg.svd(b, compute_uv=False)
    if len(spread) > 1 and spread[1] >= GAUGE_LINE * spread[0]:
        M = b.T @ a / max((a * a).sum(), 1e-300) + GAUGE_ORIENTATION_WEIGHT * M
    U, _, Vt = np.linalg.svd(M)
    Q = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt  # world rotation initial_from_refined
    a = a @ Q.T
    scale = float((a * b).sum() / max((a * a).sum(), 1e-300))
    S = np.eye(4)
    S[:3, :3] = scale * Q
    S[:3, 3] = c_init.mean(0) - scale * Q @ c_ref.mean(0)
    cams = refined @ np.linalg.inv(S)
    cams[:, :3, :] *= scale  # back to a rigid cam_from_world
    return cams, S


def pose_corrections(refined: np.ndarray, initial: np.ndarray, extent: float) -> dict:
    """Per-camera rotation (degrees) and centre change (world units, % of extent)."""
    rel = refined[:, :3, :3] @ np.swapaxes(initial[:, :3, :3], 1, 2)
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
    moved = np.linalg.norm(np.linalg.inv(refined)[:, :3, 3] - np.linalg.inv(initial)[:, :3, 3], axis=1)
    return dict(rotation_deg=np.rad2deg(np.arccos(cos)).tolist(), center=moved.tolist(),
                center_pct_extent=(100 * moved / extent).tolist())


def shared_turn(refined: np.ndarray, initial: np.ndarray) -> tuple[np.ndarray, dict]:
    """``(turn [3, 3], detail)``: refined_from_initial in the cameras' own frames, the turn
    every camera shares, from the initial ``cam_from_world [C, 4, 4]`` to the ``refined``
    ones (both in the initial frame, after ``gauge_to_initial``, which fits the centres and
    so leaves a turn in place to this).

    The chordal mean ω̄ of each camera's R_ref R_initᵀ (``sfm.align.mean_rotation``), shrunk
    toward none by James–Stein's positive-part factor (1 − σ²/‖ω̄‖²)₊ (three axes), σ² the
    per-axis variance of that mean from the cameras' spread about it: a turn the cameras do
    not agree on is mostly the mean of their own errors. The model turned or slid with the
    rest (cameras facing one wall yaw together while the model slides along it), so a photo
    the refinement did not see, from the same capture, needs the turn to see the model as
    the others do. One camera tells no spread: no turn. ``detail``: the applied ``turn_deg``
    and the ``mean_deg`` (rotation vectors, degrees; x right, y down, z forward),
    ``mean_sigma_deg`` (σ) and ``shrink``."""
    from scipy.spatial.transform import Rotation

    from ..sfm.align import mean_rotation

    rel = refined[:, :3, :3] @ np.swapaxes(initial[:, :3, :3], 1, 2)  # [C, 3, 3] cam-frame refined_from_initial
    mean_R = mean_rotation(rel)
    mean = Rotation.from_matrix(mean_R).as_rotvec()  # [3] radians
    spread = Rotation.from_matrix(mean_R.T @ rel).as_rotvec()  # [C, 3]: each camera's turn about the mean
    n = len(rel)
    var = float((spread ** 2).sum() / (3 * (n - 1) * n)) if n > 1 else math.inf
    shrink = max(0.0, 1.0 - var / max(float(mean @ mean), 1e-300))
    turn = Rotation.from_rotvec(shrink * mean).as_matrix()
    return turn, dict(turn_deg=np.rad2deg(shrink * mean).tolist(), mean_deg=np.rad2deg(mean).tolist(),
                      mean_sigma_deg=float(np.rad2deg(math.sqrt(var))) if n > 1 else None, shrink=shrink)


def with_focal_scale(K: np.ndarray, scale: float) -> np.ndarray:
    """``K [3, 3]`` with its focal lengths × ``scale`` and its principal point kept, as
    ``CameraPoses.camera`` corrects it."""
    out = np.array(K, np.float64, copy=True)
    out[0, 0] *= scale
    out[1, 1] *= scale
    return out


def turned_in_place(cam_from_world: np.ndarray, turn: np.ndarray) -> np.ndarray:
    """``cam_from_world [..., 4, 4]`` turned by ``turn [3, 3]`` in their own frames about
    their centres (R ← turn · R, centre kept)."""
    out = np.array(cam_from_world, np.float64, copy=True)
    out[..., :3, :3] = turn @ out[..., :3, :3]
    out[..., :3, 3] = (turn @ out[..., :3, 3:])[..., 0]  # t = −R c: turned with R, c unchanged
    return out


def perturb(cam_from_world: np.ndarray, rotation_deg: float, translation: float, seed: int = 0,
            protocol: str = "fixed") -> np.ndarray:
    """Noisy copies of ``cam_from_world [C, 4, 4]`` (benchmarks and tests).

    ``fixed``: each camera rotated by exactly ``rotation_deg`` about a random axis and moved
    by exactly ``translation`` (world units) in a random direction. ``barf``: BARF's
    protocol, δ ~ N(0, σ²) per se(3) component with σ = ``rotation_deg`` in radians (0.15 in
    BARF) for ω and ``translation`` for ν, applied on the world side as BARF composes it
    (its ``compose([noise, pose])`` is pose ∘ noise): cam_from_world ← cam_from_world ·
    exp(δ), each camera turned about the world's origin (the object) rather than about itself."""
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
    noise = se3_exp(torch.from_numpy(delta)).numpy()
    out = cam_from_world @ noise if protocol == "barf" else noise @ cam_from_world
    if protocol != "barf":  # move the centre by exactly ``translation``
        world_from_cam = np.linalg.inv(out)
        world_from_cam[:, :3, 3] += translation * move
        out = np.linalg.inv(world_from_cam)
    return out


def image_jacobian(rgb: Tensor, depth: Tensor, alpha: Tensor, K: Tensor, extent: float) -> Tensor:
    """``J [H, W, C, 6]``: d rendered colour (or feature maps) / d x for the increment
    x = (ω, ν / extent) of ``exp(ω, ν) · cam_from_world``, the direct-alignment Jacobian of
    photometric SLAM: the image gradient of ``rgb [H, W, C]`` (colour, or maps that move
    with the image) times the pixel's motion ∂u/∂x, from the point
    X_c = Z K⁻¹ (u, v, 1) at the rendered ``depth [H, W]`` (pixels with ``alpha`` < 0.5, i.e.
    background and silhouettes, take the median depth of the object's pixels). A scene
    point moves by dX_c = ω × X_c + ν, so its pixel by (du/dX_c) [−[X_c]× | I], and the
    image seen there by −∇I · that."""
    H, W = depth.shape
    solid = alpha > 0.5
    far = depth[solid].median() if bool(solid.any()) else depth.new_tensor(1.0)
    Z = torch.where(solid, depth, far).clamp(min=1e-6)
    v, u = torch.meshgrid(torch.arange(H, dtype=Z.dtype, device=Z.device) + 0.5,
                          torch.arange(W, dtype=Z.dtype, device=Z.device) + 0.5, indexing="ij")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x, y = (u - cx) / fx, (v - cy) / fy  # normalised coordinates; X_c = Z (x, y, 1)
    zero = torch.zeros_like(x)
    du = torch.stack([-x * y, 1 + x * x, -y, extent / Z, zero, -extent * x / Z], -1) * fx  # [H, W, 6]
    dv = torch.stack([-(1 + y * y), x * y, x, zero, extent / Z, -extent * y / Z], -1) * fy
    gy, gx = torch.gradient(rgb, dim=(0, 1))  # [H, W, 3] each, per pixel
    return -(gx[..., None] * du[:, :, None] + gy[..., None] * dv[:, :, None])


# the pyramid of ``smooth_features``: blurs of σ × these
FEATURE_OCTAVES = (1.0, 2.0, 4.0)


def smooth_features(image: Tensor, sigma: float) -> Tensor:
    """DBARF-like smooth feature maps ``[H, W, 5 L]`` of ``image [H, W, 3]``, built by hand
    (no pretrained network is reachable): for each level s = σ × ``FEATURE_OCTAVES``
    the colour blurred by s, and the magnitudes of the grey image's x and y gradients blurred
    by s and scaled by 2 s (an edge of contrast c peaks near c at every level). Blurred
    gradient magnitudes form a smooth ridge along each edge whatever its polarity or the
    colours beside it, so they pull a misplaced edge in from about s pixels away where the
    colour residual of a blurred, not yet consistent render and a photo may not; the coarse
    levels give the wide basin, the finer ones keep the precision. Below σ = 1 px (the end of
    the coarse-to-fine schedule) the colour alone, blurred as ``blur`` blurs it. L is
    ``len(FEATURE_OCTAVES)``. The channels are not normalised: in texture the edge channels
    grow with s (about 2 s × the mean gradient), beyond the colour's range."""
    if sigma < 1.0:
        return blur(image, sigma)
    grey = image.mean(-1)
    gy, gx = torch.gradient(grey, dim=(0, 1))
    edges = torch.stack([gx.abs(), gy.abs()], -1)
    maps = []
    for octave in FEATURE_OCTAVES:
        s = sigma * octave
        maps += [blur(image, s), 2 * s * blur(edges, s)]
    return torch.cat(maps, -1)


# the direct step's pixels when the photos have no alpha: a render's empty pixels are white (the
# background) where the photo shows sky or what the model lacks, an edge the photo lacks that
# pulls every camera the same way. Herz-Jesus-P8 (SfM cameras, 2000 steps at 192 px): 2.22° after
# refinement with all pixels, 0.36° with these (2026-12-23)
NO_ALPHA_MIN_ALPHA = 0.9

# the direct step's Huber threshold on the colour residual (and the scale of its prior)
HUBER = 0.1


def direct_step(rgb: Tensor, depth: Tensor, alpha: Tensor, target: Tensor, K: Tensor, extent: float,
                damping: float = 1e-2, huber: float = HUBER, sigma: float = 0.0, min_alpha: float = 0.0,
                features: bool = False, prior: Tensor | None = None, x: Tensor | None = None) -> Tensor:
    """The Gauss–Newton increment ``ε [6]`` (ω, ν / extent) that best explains ``target`` from
    one render (``rgb``, ``depth``, ``alpha`` at the current camera): min Σ ρ(r + J ε) with
    r = rgb − target, Huber weights (IRLS, threshold ``huber``) and Levenberg damping of
    the diagonal; both images blurred by ``sigma`` pixels first (coarse to fine), or with
    ``features`` both turned into ``smooth_features`` at ``sigma`` (a blur and its motion
    commute, so the Jacobian is the features' gradient times each pixel's motion, as for the
    colour). Pixels whose rendered alpha is at or below ``min_alpha`` are left out. With
    ``prior [6]`` (weights λ) and the camera's current correction ``x [6]`` the cost gains
    Σ λ_k (x_k + ε_k)², a Tikhonov term that holds the correction near 0 (the initial
    camera) where the photos leave it free."""
    maps = smooth_features if features else blur
    rgb, target = maps(rgb.detach(), sigma), maps(target, sigma)
    J = image_jacobian(rgb, depth.detach(), alpha.detach(), K.detach(), extent).reshape(-1, 6).double()
    r = (rgb - target).reshape(-1).double()
    w = torch.clamp(huber / r.abs().clamp(min=1e-12), max=1.0)
    if min_alpha > 0:  # only where the render has content
        w = w * (alpha.detach() > min_alpha).double()[..., None].expand(-1, -1, rgb.shape[-1]).reshape(-1)
    A, g = J.T @ (w[:, None] * J), J.T @ (w * r)
    A = A + damping * torch.diag(torch.diag(A) + 1e-12)
    if prior is not None:
        if x is None:
            raise ValueError("a prior needs the camera's current correction x")
        prior, x = prior.to(A), x.to(A)
        A, g = A + torch.diag(prior), g + prior * x
    return -torch.linalg.solve(A, g)


def twist_scale(extent: float) -> Tensor:
    """``[6]`` (1, 1, 1, extent × 3): the increment x = (ω, ν / extent) to the twist (ω, ν)."""
    return torch.tensor([1.0, 1.0, 1.0, extent, extent, extent], dtype=torch.float64)


def gauss_newton(residual, x: Tensor, iters: int, h: float = 1e-3, damping: float = 1e-3) -> Tensor:
    """Levenberg–Marquardt on ``residual(x [P]) -> r [N]`` (least squares, float64) from ``x``,
    the Jacobian by central differences of step ``h`` (2P evaluations per iteration). A step
    is taken only when it lowers |r|²; the damping grows until one does (at most 5 tries)."""
    x = x.detach().double().clone()
    r = residual(x)
    cost, eye = float(r @ r), torch.eye(len(x), dtype=torch.float64)
    for _ in range(iters):
        J = torch.stack([(residual(x + h * e) - residual(x - h * e)) / (2 * h) for e in eye], 1)  # [N, P]
        A, g = J.T @ J, J.T @ r
        for _ in range(5):
            step = torch.linalg.solve(A + damping * torch.diag(torch.diag(A) + 1e-12), -g)
            r_new = residual(x + step)
            if float(r_new @ r_new) < cost:
                x, r, cost, damping = x + step, r_new, float(r_new @ r_new), damping / 3
                break
            damping *= 5
    return x


@torch.no_grad()
def align_camera(render, K: Tensor, cam_from_world: Tensor, target: Tensor, x: Tensor, extent: float,
                 iters: int = 4, blur_levels=(2.0, 0.0)) -> Tensor:
    """Direct image alignment of one camera against a frozen scene: the increment
    ``x [6]`` = (ω, ν / extent) of ``exp(ω, ν) · cam_from_world`` that minimises the squared
    difference of ``render(K, cam_from_world) -> rgb [H, W, 3]`` and ``target [H, W, 3]``,
    both blurred, level by level, coarse to fine (Lucas–Kanade on the rendered scene). A
    second-order step: one Adam step per visit cannot follow the narrow valley where a small
    rotation and a translation move the image alike."""
    scale = twist_scale(extent)
    V0 = cam_from_world.detach().double()
    for sigma in blur_levels:
        tgt = blur(target, sigma)

        def residual(y, sigma=sigma, tgt=tgt):
            V = (se3_exp(y * scale) @ V0).to(cam_from_world.dtype)
            return (blur(render(K, V), sigma) - tgt).reshape(-1).double()

        x = gauss_newton(residual, x, iters)
    return x


def fit_pose(render, K: Tensor, cam_from_world: Tensor, target: Tensor, extent: float, iters: int = 4,
             blur_levels=(2.0, 0.0)) -> Tensor:
    """Test-time pose (BARF's protocol): the scene frozen, one camera aligned to its photo from
    ``cam_from_world`` (``align_camera``); returns the fitted ``cam_from_world [4, 4]``."""
    x = align_camera(render, K, cam_from_world, target, torch.zeros(6, dtype=torch.float64), extent, iters,
                     blur_levels)
    return (se3_exp(x * twist_scale(extent)) @ cam_from_world.double()).to(cam_from_world.dtype)
