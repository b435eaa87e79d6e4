"""The 3DGS training recipe, kept thin: ``step``, ``evaluate``, ``checkpoint`` / ``restore``.

``python -m core train --scene DIR --out DIR [--steps N] [--downscale F]`` writes
``OUT/gaussians.ply`` (graphdeco format), ``OUT/checkpoint.pt`` (every
``checkpoint_every`` steps; ``--resume`` continues exactly), ``OUT/log.json`` (the training
curve) and ``OUT/config.json``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..config import field, to_jsonable, validate
from ..errors import Interrupted, TesseraError
from ..interrupt import stop_requests
from ..io.atomic import atomic_write, atomic_write_text
from ..io.outdir import claim_output
from ..io.ply import read_ply, write_ply
from ..io.scene import read_scene
from .choices import Background, Device, PoseSolver
from .data import View, load_views, photo_has_alpha, scene_extent, split_train_test
from .loss import photometric_loss, psnr, ssim
from .model import (gaussians_from_params, init_from_points, params_from_gaussians, random_points_in_view,
                    sh_content_degree)
from .poses import NO_ALPHA_MIN_ALPHA, CameraPoses, PoseConfig, align_camera, blur
from .render import rasterize
from .snapshots import Snapshots
from .strategy import HELD, DefaultStrategy, DensifyConfig

def background_of(value) -> Background:
    """``Background`` of a config value (enum or string); ``TesseraError`` if unknown."""
    try:
        return Background(value)
    except ValueError:
        raise TesseraError(f"unknown background {value!r} (white or black)") from None


@dataclass
class TrainConfig:
    """Training one scene (defaults: the 3DGS reference recipe)."""

    scene: Path = field(help="scene folder (transforms.json or sparse/ COLMAP model, images)")
    out: Path = field(help="output folder")
    steps: int = field(30_000, "training steps", ge=1)
    downscale: float = field(1.0, "divide image width and height by this", gt=0)
    background: Background = field(Background.WHITE, "background colour")
    random_background: bool = field(False, "photos with alpha: train on a random background colour each step "
                                           "(the photo recomposited from its alpha), so that no background-"
                                           "coloured haze is learnt where the photos are transparent; "
                                           "evaluation and outputs stay on --background")
    seed: int = field(0, "seed of view order, initialisation and splits")
    sh_degree: int = field(3, "final SH degree", ge=0, le=3)
    sh_every: int = field(1000, "steps between SH degree increases", ge=1)
    lr_means: float = field(1.6e-4, "initial position lr (× scene extent)", gt=0)
    lr_means_final: float = field(1.6e-6, "final position lr (× scene extent), exponential decay", gt=0)
    lr_sh0: float = field(2.5e-3, "lr of the DC colour", ge=0)
    lr_shN: float = field(2.5e-3 / 20, "lr of the higher SH coefficients", ge=0)
    lr_opacity: float = field(0.05, "lr of opacity logits", ge=0)
    lr_scales: float = field(5e-3, "lr of log-scales", ge=0)
    lr_quats: float = field(1e-3, "lr of quaternions", ge=0)
    ssim_weight: float = field(0.2, "λ in (1 − λ)·L1 + λ·D-SSIM", ge=0, le=1)
    init_points: int = field(100_000, "random initial Gaussians when the scene has no sparse points", ge=1)
    init: Path | None = field(None, "start from these Gaussians (a PLY, e.g. register --apply's merged.ply) "
                                    "instead of points")
    test_every: int = field(8, "hold out every n-th view when the scene has no test split", ge=1)
    checkpoint_every: int = field(1000, "steps between checkpoints", ge=1)
    snapshot_every: int = field(0, "write OUT/snapshots/step_N.ply every N steps, with the wall time to it in "
                                   "OUT/snapshots/times.json (0: none)", ge=0)
    progress_every: int = field(10, "steps between progress reports", ge=1)
    progress_json: bool = field(False, "one JSON object per line on stdout instead of a progress bar")
    resume: bool = field(False, "continue from OUT/checkpoint.pt")
    threads: int = field(0, "CPU threads (0: all cores)", ge=0)
    device: Device = field(Device.CPU, "torch device of parameters and images")
    densify: DensifyConfig = field(DensifyConfig, "adaptive density control")
    refine_poses: bool = field(False, "optimise the training cameras' poses with the Gaussians")
    pose: PoseConfig = field(PoseConfig, "pose refinement (with --refine-poses)")


def training_device(cfg: TrainConfig) -> torch.device:
    """The torch device of ``cfg.device``; ``TesseraError`` if unknown or absent."""
    try:
        device = Device(cfg.device)
    except ValueError:
        raise TesseraError(f"unknown device {cfg.device!r} (cpu, cuda or mps)") from None
    mps = getattr(torch.backends, "mps", None)
    available = {Device.CPU: True, Device.CUDA: torch.cuda.is_available(),
                 Device.MPS: mps is not None and mps.is_available()}
    if not available[device]:
        raise TesseraError(f"device {device.value!r} is not available to this torch "
                           f"({torch.__version__}): use --device cpu")
    return torch.device(device.value)


@dataclass
class TrainHooks:
    """What a caller (blockwise training) adds to a trainer, given at construction."""

    extra_loss: Callable[[dict], torch.Tensor] | None = None  # params -> scalar added to the loss
    decay_from: int | None = None  # from this step every lr decays exponentially ...
    decay_to: float = 0.1  # ... to this fraction of itself by the last step
    held_rows: Callable[[int], torch.Tensor | None] | None = None  # step -> rows Adam must leave as they are


@dataclass
class StepRecord:
    """One training step, as the log, the progress output and blockwise training read it."""

    step: int
    loss: float
    psnr: float
    gaussians: int
    cloned: int = 0
    split: int = 0
    pruned: int = 0
    seconds: float = 0.0  # wall time of the step


def _view_on(view: View, device: torch.device) -> View:
    alpha = None if view.alpha is None else view.alpha.to(device)
    mask = None if view.mask is None else view.mask.to(device)
    return replace(view, image=view.image.to(device), alpha=alpha, mask=mask)


NO_ALPHA = ("--random-background needs photos with an alpha channel and this one has none: "
            "drop --random-background or give photos with alpha")


def _require_alpha(views: list[View]) -> None:
    """``TesseraError`` naming the first photo without an alpha channel (random background)."""
    for v in views:
        if v.alpha is None:
            raise TesseraError(NO_ALPHA, v.frame.image_path if v.frame is not None else v.name)


def check_random_background(cfg: TrainConfig) -> None:
    """With ``random_background``: every training photo of the scene has alpha (headers only),
    checked before anything is written or spawned; ``TesseraError`` naming the first that has not."""
    if not cfg.random_background:
        return
    train_frames, _ = split_train_test(read_scene(cfg.scene, load_points=False), cfg.test_every)
    for f in train_frames:
        if not photo_has_alpha(f.image_path):
            raise TesseraError(NO_ALPHA, f.image_path)


class Trainer:
    def __init__(self, cfg: TrainConfig, train_views: list[View] | None = None,
                 test_views: list[View] | None = None, init=None, tags: torch.Tensor | None = None,
                 hooks: TrainHooks | None = None, lr_scale: float = 1.0, means_lr_scale: float | None = None):
        """``lr_scale``: every Gaussian lr × this, ``means_lr_scale`` (by default the same)
        the position lr's instead (a block's: ``blocks.train.block_lr_scales``)."""
        background = background_of(cfg.background)
        self.cfg = cfg
        self.device = training_device(cfg)
        self.bg = torch.tensor(background.rgb, device=self.device)
        scene = None
        if train_views is None:
            scene = read_scene(cfg.scene)
            train_f, test_f = split_train_test(scene, cfg.test_every)
            bg = background.rgb
            train_views = load_views(scene, cfg.downscale, bg, train_f)
            test_views = load_views(scene, cfg.downscale, bg, test_f)
        if not train_views:
            raise TesseraError("no training views", cfg.scene)
        if cfg.random_background:
            _require_alpha(train_views)
        self.train_views = [_view_on(v, self.device) for v in train_views]
        self.test_views = [_view_on(v, self.device) for v in test_views or []]
        self.extent = scene_extent([v.camera for v in train_views])
        self.lr_scale = float(lr_scale)
        self.means_lr_scale = self.lr_scale if means_lr_scale is None else float(means_lr_scale)
        self.scene_points = None if scene is None or scene.points is None else (scene.points, scene.colors)
        if init is not None:
            g = init
        else:
            g = read_ply(cfg.init) if cfg.init is not None else self._initial_gaussians(scene)
        self.params = {n: torch.nn.Parameter(p.data.to(self.device))
                       for n, p in params_from_gaussians(g, cfg.sh_degree).items()}
        # a trained field (--init) renders at the SH degree it was trained to from the
        # first step: the schedule's degree 0 would fit the DC to what its higher bands
        # already show, and they would count twice once the degree rises
        self.sh_start = min(sh_content_degree(g.sh), cfg.sh_degree)
        self.optimizers = self._optimizers()
        # nothing densifies or resets at the last step: a reset there (--steps 3000 hits
        # reset_every) would write a model of near-transparent Gaussians, new ones untrained
        densify = replace(cfg.densify, refine_stop=min(cfg.densify.refine_stop, cfg.steps - 1))
        if cfg.refine_poses:
            densify = replace(densify, reset_every=min(densify.reset_every, cfg.pose.opacity_reset))
        self.strategy = DefaultStrategy(densify, self.extent, len(g), tags, self.device)
        self.step_count = 0
        self.log: list[StepRecord] = []
        self.hooks = hooks or TrainHooks()
        self.poses = None
        self.pose_solver = PoseSolver(cfg.pose.solver)
        if cfg.refine_poses:
            if len(self.train_views) < 2:
                raise TesseraError(f"--refine-poses needs at least 2 training views, the scene has "
                                   f"{len(self.train_views)}", cfg.scene)
            cfg.pose.sweep_levels()  # a bad --pose-sweep-blur fails now, not after hours
            if any(v.tiles is not None for v in self.train_views):
                raise TesseraError("--refine-poses with views rendered in part (--own-pixels) is not supported: "
                                   "the pose steps read whole photos")
            if cfg.pose.focal and self.pose_solver is not PoseSolver.ADAM:
                raise TesseraError("--pose-focal needs --pose-solver adam (the direct solver moves poses only)")
            if (cfg.pose.prior_deg or cfg.pose.prior_pct) and self.pose_solver is PoseSolver.ADAM:
                raise TesseraError("--pose-prior-deg/--pose-prior-pct need --pose-solver direct (the prior is a "
                                   "term of its step)")
            if cfg.pose.min_alpha is None:  # the direct step's pixels, by the photos
                alpha = NO_ALPHA_MIN_ALPHA if any(v.alpha is None for v in self.train_views) else 0.0
                self.cfg = cfg = replace(cfg, pose=replace(cfg.pose, min_alpha=alpha))
            self.poses = CameraPoses(len(self.train_views), cfg.pose, self.extent, cfg.steps, self.device)

    def _initial_gaussians(self, scene):
        if scene is not None and scene.points is not None and len(scene.points) >= 4:
            return init_from_points(scene.points, scene.colors)
        pts, cols = random_points_in_view([v.camera for v in self.train_views], self.cfg.init_points,
                                          self.cfg.seed)
        return init_from_points(pts, cols)

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        c = self.cfg
        lrs = dict(means=c.lr_means * self.extent, quats=c.lr_quats, log_scales=c.lr_scales,
                   opacity_logits=c.lr_opacity, sh0=c.lr_sh0, shN=c.lr_shN)
        lrs = {n: lr * (self.means_lr_scale if n == "means" else self.lr_scale) for n, lr in lrs.items()}
        fused = all(p.device.type == "cpu" for p in self.params.values())  # one kernel per step
        self.base_lrs = lrs
        return {n: torch.optim.Adam([p], lr=lrs[n], eps=1e-15, fused=fused) for n, p in self.params.items()}

    def _set_lrs(self, step: int) -> None:
        """Position lr on its schedule; with ``hooks.decay_from`` every lr also decays
        exponentially to ``decay_to`` by the end (shrinking local steps make ADMM consensus
        converge; blockwise training keeps them by default, the shrink cost PSNR)."""
        scale, h = 1.0, self.hooks
        if h.decay_from is not None and step >= h.decay_from:
            t = (step - h.decay_from) / max(self.cfg.steps - h.decay_from, 1)
            scale = h.decay_to ** min(t, 1.0)
        for n, opt in self.optimizers.items():
            lr = self.means_lr(step) if n == "means" else self.base_lrs[n]
            opt.param_groups[0]["lr"] = lr * scale

    def means_lr(self, step: int) -> float:
        """Exponential decay from lr_means to lr_means_final over the run (× extent × means_lr_scale)."""
        t = min(step / max(self.cfg.steps, 1), 1.0)
        c = self.cfg
        lr = math.exp((1 - t) * math.log(c.lr_means) + t * math.log(c.lr_means_final))
        return lr * self.extent * self.means_lr_scale

    def index_at(self, step: int) -> int:
        """Deterministic shuffled order: a permutation per epoch, seeded by (seed, epoch)."""
        n = len(self.train_views)
        perm = np.random.default_rng((self.cfg.seed, step // n)).permutation(n)
        return int(perm[step % n])

    def view_at(self, step: int) -> View:
        return self.train_views[self.index_at(step)]

    def camera(self, view: View, index: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``K [3, 3]``, ``cam_from_world [4, 4]`` of a view; training view ``index`` refined."""
        K, V = view.K.to(self.device), view.cam_from_world.to(self.device)
        if self.poses is not None and index is not None:
            with torch.set_grad_enabled(self.pose_solver is PoseSolver.ADAM):  # direct: no pose gradient
                return self.poses.camera(index, K, V)
        return K, V

    def render(self, view: View, sh_degree: int | None = None, index: int | None = None,
               background: torch.Tensor | None = None, tiles: torch.Tensor | None = None):
        """The view rendered (training view ``index`` at its refined pose) on ``background``
        ``[3]`` (default: ``--background``), only its ``tiles`` when given (``rasterize``)."""
        p = self.params
        degree = self.cfg.sh_degree if sh_degree is None else sh_degree
        K, V = self.camera(view, index)
        bg = self.bg if background is None else background
        return rasterize(p["means"], p["quats"], p["log_scales"], p["opacity_logits"], (p["sh0"], p["shN"]),
                         K, V, view.camera.width, view.camera.height, background=bg, sh_degree=degree,
                         tiles=tiles)

    def step_background(self, step: int, view: View) -> tuple[torch.Tensor, torch.Tensor]:
        """(background ``[3]``, target ``[H, W, 3]``) of a training step: ``--background``
        and the photo as loaded, or with ``random_background`` a colour drawn from (seed, step)
        (the same after a resume) and the photo recomposited on it from its alpha ``[H, W]``:
        photo = C + bg₀(1 − α) as loaded, so C + bg(1 − α) = photo + (bg − bg₀)(1 − α)."""
        if not self.cfg.random_background:
            return self.bg, view.image
        colour = np.random.default_rng((self.cfg.seed, step)).random(3, dtype=np.float32)
        bg = torch.from_numpy(colour).to(self.device)
        return bg, view.image + (bg - self.bg) * (1.0 - view.alpha)[..., None]

    def sh_degree_at(self, step: int) -> int:
        """SH degree rendered at ``step``: one more every ``sh_every`` steps (after the pose
        hold), never below the degree the initial field (``--init``) already uses."""
        hold = self.cfg.pose.sh_hold if self.poses is not None else 0
        scheduled = 0 if step < hold else min((step - hold) // self.cfg.sh_every, self.cfg.sh_degree)
        return max(scheduled, self.sh_start)

    def image_loss(self, rgb: torch.Tensor, target: torch.Tensor, step: int,
                   mask: torch.Tensor | None = None) -> torch.Tensor:
        """Photometric loss (over ``mask [H, W]`` when given); coarse to fine (pose
        refinement): both images blurred early."""
        pc = self.cfg.pose
        if self.poses is not None and step < pc.blur_steps:
            sigma = pc.blur_sigma * (1 - step / pc.blur_steps)
            rgb, target = blur(rgb, sigma), blur(target, sigma)
        return photometric_loss(rgb, target, self.cfg.ssim_weight, mask)

    def loss(self, rgb: torch.Tensor, target: torch.Tensor, step: int,
             mask: torch.Tensor | None = None) -> torch.Tensor:
        """``image_loss`` + the hooks' extra term."""
        loss = self.image_loss(rgb, target, step, mask)
        if self.hooks.extra_loss is not None:
            loss = loss + self.hooks.extra_loss(self.params)
        return loss

    def step(self) -> StepRecord:
        """One iteration: render a view, loss, backward, densify, Adam."""
        t0 = time.perf_counter()
        s = self.step_count
        index = self.index_at(s)
        view = self.train_views[index]
        for opt in self._all_optimizers():
            opt.zero_grad(set_to_none=True)
        self._set_lrs(s)
        bg, target = self.step_background(s, view)
        out = self.render(view, self.sh_degree_at(s), index, bg, view.tiles)
        self.strategy.pre_backward(out)
        loss = self.loss(out.rgb, target, s, view.mask)
        loss.backward()
        self._adam_step(s)
        if self.poses is not None:
            self._pose_update(index, view, out, s, target)
        self.step_count = s + 1
        if self.poses is not None and self.step_count in self.sweep_steps():
            self.pose_sweep()
        refined = self.strategy.post_backward(self.step_count, self.params, self.optimizers, out,
                                              view.camera.width, view.camera.height)
        rgb, image = out.rgb.detach(), target
        if view.mask is not None:  # the pixels it learnt from
            rgb, image = rgb[view.mask], image[view.mask]
        trained = int((self.strategy.tags != HELD).sum())  # a blockwise halo's held copies are another's
        rec = StepRecord(self.step_count, loss.item(), psnr(rgb, image), trained, **refined,
                         seconds=time.perf_counter() - t0)
        self.log.append(rec)
        return rec

    @torch.no_grad()
    def _adam_step(self, step: int) -> None:
        """Adam on the Gaussians, leaving the rows ``hooks.held_rows(step)`` names as they were
        (their values come from outside: blockwise consensus)."""
        held = self.hooks.held_rows(step) if self.hooks.held_rows is not None else None
        kept = None if held is None else {n: p[held].clone() for n, p in self.params.items()}
        for opt in self.optimizers.values():
            opt.step()
        for n, value in (kept or {}).items():
            self.params[n][held] = value

    def _pose_update(self, index: int, view: View, out, step: int, target: torch.Tensor) -> None:
        if self.pose_solver is PoseSolver.DIRECT:
            K = self.camera(view, index)[0].detach()
            self.poses.direct_update(index, out, target, K, step)
        else:
            self.poses.step(step)

    def sweep_steps(self) -> set[int]:
        """Steps after which a pose sweep runs: ``pose.sweeps`` of them spread over densification."""
        k, stop = self.cfg.pose.sweeps, min(self.cfg.densify.refine_stop, self.cfg.steps)
        return {round(stop * (j + 1) / (k + 1)) for j in range(k)} if k > 0 else set()

    def initial_cameras(self) -> np.ndarray:
        """The training cameras' initial cam_from_world ``[C, 4, 4]`` (float64)."""
        return np.stack([v.camera.cam_from_world for v in self.train_views]).astype(np.float64)

    def refined_cameras(self) -> np.ndarray:
        """The training cameras' cam_from_world ``[C, 4, 4]`` now, in the trained frame."""
        return self.poses.refined(self.initial_cameras())

    def in_training_frame(self, views: list[View], held_out: bool = False) -> list[View]:
        """``views`` (cameras in the initial frame) seen in the frame the Gaussians are trained
        in: with pose refinement that frame drifts by a similarity, the gauge that
        ``save_outputs`` removes from the written model (``poses.gauge_to_initial``).
        ``held_out``: the views are photos the refinement did not see; each is first turned
        as the training cameras turned together in their own frames (``poses.shared_turn``)
        and given their focal scale, the camera ``OUT/cameras`` gives it."""
        if self.poses is None:
            return views
        from .poses import gauge_to_initial, shared_turn
        from .refined import held_out_camera

        initial = self.initial_cameras()
        cams, S = gauge_to_initial(self.refined_cameras(), initial)  # S: initial_from_trained
        turn = shared_turn(cams, initial)[0] if held_out else np.eye(3)
        f = self.poses.focal_scale() if held_out else 1.0
        scale = np.cbrt(np.linalg.det(S[:3, :3]))
        out = []
        for v in views:
            cam = held_out_camera(v.camera, turn, f)
            V = cam.cam_from_world @ S
            V[:3] /= scale  # rigid again: the camera sees the trained frame's scale
            out.append(replace(v, camera=replace(cam, cam_from_world=V)))
        return out

    def frozen_render(self, sh_degree: int | None = None):
        """``render(K, cam_from_world, width, height) -> rgb [H, W, 3]`` of the Gaussians as they
        are now, with no gradient to them (pose fitting, evaluation)."""
        p = {n: t.detach() for n, t in self.params.items()}
        degree = self.cfg.sh_degree if sh_degree is None else sh_degree
        return lambda K, V, w, h: rasterize(p["means"], p["quats"], p["log_scales"], p["opacity_logits"],
                                            (p["sh0"], p["shN"]), K, V, w, h, background=self.bg,
                                            sh_degree=degree).rgb

    def pose_sweep(self) -> None:
        """Every training camera fitted alone (Gaussians frozen), from its current correction."""
        render = self.frozen_render(self.sh_degree_at(self.step_count))
        pc, P = self.cfg.pose, self.poses
        levels = pc.sweep_levels()
        for i, view in enumerate(self.train_views):
            w, h = view.camera.width, view.camera.height
            K = P.camera(i, view.K.to(self.device), view.cam_from_world.to(self.device))[0]
            x = align_camera(lambda K, V: render(K, V, w, h), K, view.cam_from_world.to(self.device), view.image,
                             torch.cat([P.rot[i], P.trans[i]]), self.extent, pc.sweep_iters, levels)
            with torch.no_grad():
                P.rot[i].copy_(x[:3])
                P.trans[i].copy_(x[3:])

    def _all_optimizers(self) -> list[torch.optim.Optimizer]:
        return list(self.optimizers.values()) + ([self.poses.optimizer] if self.poses is not None else [])

    @torch.no_grad()
    def evaluate(self, views: list[View] | None = None, test_pose_iters: int = 0, held_out: bool = True) -> dict:
        """Mean PSNR and SSIM over ``views`` (default: the held-out ones), at the cameras
        ``OUT/cameras`` gives them when ``held_out`` (``in_training_frame``); with
        ``test_pose_iters``, after fitting each view's pose with the Gaussians frozen."""
        views = self.test_views if views is None else views
        if not views:
            return {}
        views = self.in_training_frame(views, held_out)
        render = self.frozen_render()
        cams = [v.cam_from_world.to(self.device) for v in views]
        if test_pose_iters > 0:
            from .evaluate import test_time_cameras

            cams = test_time_cameras(render, views, test_pose_iters, self.extent)
        scores = []
        for v, V in zip(views, cams):
            rgb = render(v.K.to(self.device), V, v.camera.width, v.camera.height)
            scores.append((psnr(rgb, v.image), float(ssim(rgb, v.image))))
        return dict(psnr=float(np.mean([s[0] for s in scores])), ssim=float(np.mean([s[1] for s in scores])),
                    views=len(views))

    # --- checkpoints --------------------------------------------------------------------------

    def state_dict(self) -> dict:
        return dict(step=self.step_count, params={n: p.data for n, p in self.params.items()},
                    optimizers={n: o.state_dict() for n, o in self.optimizers.items()},
                    strategy=self.strategy.state.state_dict(), tags=self.strategy.tags,
                    log=[asdict(r) for r in self.log], config=to_jsonable(self.cfg),
                    poses=None if self.poses is None else self.poses.state_dict(), sh_start=self.sh_start,
                    lr_scale=self.lr_scale, means_lr_scale=self.means_lr_scale)

    def checkpoint(self, path: Path) -> None:
        with atomic_write(path) as f:
            torch.save(self.state_dict(), f)

    def restore(self, path: Path) -> None:
        try:
            state = torch.load(path, map_location=self.device, weights_only=False)
        except Exception as e:
            raise TesseraError(f"cannot read checkpoint: {e}", path) from None
        self._check_resumable(state, path)
        self.params = {n: torch.nn.Parameter(t.clone()) for n, t in state["params"].items()}
        self.optimizers = self._optimizers()
        for n, o in self.optimizers.items():
            o.load_state_dict(state["optimizers"][n])
        for k, v in state["strategy"].items():
            setattr(self.strategy.state, k, v)
        self.strategy.tags = state["tags"]
        self.step_count, self.log = state["step"], [StepRecord(**r) for r in state["log"]]
        self.sh_start = int(state.get("sh_start", 0))  # the run's own, whatever --init says now
        if self.poses is not None and state.get("poses") is not None:
            self.poses.load_state_dict(state["poses"])

    RESUME_KEYS = ("scene", "downscale", "sh_degree", "seed", "background", "random_background", "test_every",
                   "refine_poses")

    def _check_resumable(self, state: dict, path: Path) -> None:
        """The checkpoint was written by this scene and these settings, at or before --steps."""
        saved, now = dict(state.get("config") or {}), to_jsonable(self.cfg)
        saved.setdefault("random_background", False)  # checkpoints from before the option
        same = lambda k: (str(Path(saved[k]).resolve()) == str(Path(now[k]).resolve()) if k == "scene"  # noqa: E731
                          else saved[k] == now[k])
        diff = [f"--{k.replace('_', '-')} {saved[k]} (now {now[k]})" for k in self.RESUME_KEYS
                if k in saved and not same(k)]
        if diff:
            raise TesseraError("cannot resume: the checkpoint was trained with " + ", ".join(diff)
                               + "; use the same settings or a new --out", path)
        saved = [float(state.get(k, 1.0)) for k in ("lr_scale", "means_lr_scale")]  # × 1 before 2026-12-25
        if not all(math.isclose(a, b, rel_tol=1e-9) for a, b in zip(saved, (self.lr_scale, self.means_lr_scale))):
            raise TesseraError(f"cannot resume: the checkpoint was trained with lrs x {saved[0]:.4g} (position "
                               f"x {saved[1]:.4g}), now x {self.lr_scale:.4g} ({self.means_lr_scale:.4g}; blockwise: "
                               "--visibility-lr, since 2026-12-25); use the same settings or a new --out", path)
        if state["step"] > self.cfg.steps:
            raise TesseraError(f"cannot resume: the checkpoint is at step {state['step']}, beyond "
                               f"--steps {self.cfg.steps}", path)

    def model_gaussians(self):
        """The Gaussians now, in the initial cameras' frame (with pose refinement, the gauge
        that ``save_outputs`` applies removed)."""
        g = gaussians_from_params(self.params)
        if self.poses is None:
            return g
        from .poses import gauge_to_initial

        return g.transformed(gauge_to_initial(self.refined_cameras(), self.initial_cameras())[1])

    def save_outputs(self) -> Path:
        out = Path(self.cfg.out)
        g = gaussians_from_params(self.params)
        if self.poses is not None:
            from .refined import write_refined

            gauge = write_refined(out, [v.frame for v in self.train_views], [v.frame for v in self.test_views],
                                  self.refined_cameras(), self.poses.focal_scale(), self.extent, self.scene_points)
            g = g.transformed(gauge)
        write_ply(out / "gaussians.ply", g)
        atomic_write_text(out / "log.json", json.dumps([asdict(r) for r in self.log]))
        atomic_write_text(out / "config.json", json.dumps(to_jsonable(self.cfg), indent=2))
        return out / "gaussians.ply"


def train(cfg: TrainConfig) -> Trainer:
    """Run (or resume) training to ``cfg.steps``; write the outputs. Returns the trainer."""
    validate(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
        from .kernels import set_threads

        set_threads(cfg.threads)
    check_random_background(cfg)
    with claim_output(cfg.out, "train", [cfg.scene] + ([cfg.init] if cfg.init else [])):
        return _train(cfg)


def _train(cfg: TrainConfig) -> Trainer:
    trainer = Trainer(cfg)
    ckpt = Path(cfg.out) / "checkpoint.pt"
    if cfg.resume and ckpt.is_file():
        trainer.restore(ckpt)
    progress = Progress(cfg, trainer.step_count)
    snaps = Snapshots(cfg.out, cfg.snapshot_every, trainer.step_count)
    with stop_requests() as stopped:
        while trainer.step_count < cfg.steps:
            rec = trainer.step()
            progress.update(rec)
            if snaps.due(trainer.step_count):
                wall = snaps.elapsed()
                write_ply(snaps.path(trainer.step_count), trainer.model_gaussians())
                snaps.record(trainer.step_count, wall)
            if trainer.step_count % cfg.checkpoint_every == 0 or trainer.step_count == cfg.steps or stopped():
                trainer.checkpoint(ckpt)
            if stopped() and trainer.step_count < cfg.steps:
                progress.close()
                raise Interrupted(f"stopped at step {trainer.step_count}/{cfg.steps}, checkpoint saved: "
                                  "the same command with --resume continues exactly", cfg.out)
    progress.close()
    trainer.save_outputs()
    return trainer


class Progress:
    """A tqdm bar, or JSON lines (step, loss, PSNR, Gaussians, ETA) for the add-on."""

    def __init__(self, cfg: TrainConfig, start: int):
        self.cfg, self.start, self.t0 = cfg, start, time.perf_counter()
        self.bar = None
        if not cfg.progress_json:
            from tqdm import tqdm

            self.bar = tqdm(total=cfg.steps, initial=start, unit="step", dynamic_ncols=True)

    def update(self, rec: StepRecord) -> None:
        step = rec.step
        if step % self.cfg.progress_every and step != self.cfg.steps:
            return
        rate = (step - self.start) / max(time.perf_counter() - self.t0, 1e-9)
        eta = (self.cfg.steps - step) / rate if rate > 0 else None
        if self.bar is not None:
            self.bar.update(step - self.bar.n)
            self.bar.set_postfix(loss=f"{rec.loss:.4f}", psnr=f"{rec.psnr:.2f}", n=rec.gaussians)
        else:
            print(json.dumps(dict(step=step, total=self.cfg.steps, loss=round(rec.loss, 6),
                                  psnr=round(rec.psnr, 3), gaussians=rec.gaussians,
                                  eta_s=None if eta is None else round(eta, 1))), flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()
