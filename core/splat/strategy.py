"""Adaptive density control of the 3DGS reference: clone, split, prune, reset opacity.

A strategy with explicit state and two hooks: ``pre_backward`` keeps the screen-space
gradient of the render; ``post_backward`` accumulates statistics and, at the refine
steps, edits the Gaussian set through ``ops`` (optimizer state stays row-aligned).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..config import field
from . import ops
from .project import quat_to_rotmat


HELD = -2  # tag of a row whose values come from outside (blockwise halo): never pruned, cloned or split


@dataclass
class DensifyConfig:
    """Schedule and thresholds (defaults: the reference's)."""

    refine_start: int = field(500, "first step that densifies", ge=0)
    refine_stop: int = field(15_000, "last step that densifies", ge=0)
    refine_every: int = field(100, "steps between densifications", ge=1)
    reset_every: int = field(3000, "steps between opacity resets", ge=1)
    grow_grad2d: float = field(0.0002, "mean view-space gradient (NDC units) that grows a Gaussian", gt=0)
    grow_scale3d: float = field(0.01, "largest scale (× scene extent) that clones rather than splits", gt=0)
    prune_opacity: float = field(0.005, "opacity below which a Gaussian is pruned", ge=0, le=1)
    prune_scale3d: float = field(0.1, "largest scale (× scene extent) kept after a reset", gt=0)
    prune_scale2d: float = field(0.15, "largest screen radius (× image size) kept after a reset", gt=0)
    max_gaussians: int = field(3_000_000, "never grow beyond this many Gaussians", ge=1)


@dataclass
class DensifyState:
    grad2d: torch.Tensor  # [N] sum of view-space gradient norms
    count: torch.Tensor  # [N] views in which each Gaussian was visible
    radii: torch.Tensor  # [N] largest screen radius seen, as a fraction of the image size

    @staticmethod
    def zeros(n: int, device=None) -> "DensifyState":
        return DensifyState(*(torch.zeros(n, device=device) for _ in range(3)))

    def state_dict(self) -> dict:
        return dict(grad2d=self.grad2d, count=self.count, radii=self.radii)


class DefaultStrategy:
    def __init__(self, cfg: DensifyConfig, scene_extent: float, n: int, tags: torch.Tensor | None = None,
                 device=None):
        self.cfg, self.extent, self.device = cfg, scene_extent, torch.device(device or "cpu")
        self.state = DensifyState.zeros(n, self.device)
        # [N] int64 per-Gaussian tag carried through every row edit; rows tagged ≥ 0 are
        # frozen (the blockwise trainer's shared Gaussians): never pruned or split, and
        # where they would grow they are cloned into an untagged (local) copy; rows tagged
        # HELD are never pruned, cloned or split (an opacity reset clamps them as it clamps
        # their trainer's)
        self.tags = torch.full((n,), -1, dtype=torch.long, device=self.device) if tags is None \
            else tags.to(self.device, copy=True)

    def pre_backward(self, out) -> None:
        """Keep the gradient of the screen-space means (``out.means2d``) for statistics."""
        if out.means2d.requires_grad:
            out.means2d.retain_grad()

    @torch.no_grad()
    def post_backward(self, step: int, params, optimizers, out, width: int, height: int) -> dict:
        """Accumulate statistics; refine, prune and reset on schedule. Returns counts."""
        cfg = self.cfg
        if step < cfg.refine_stop:
            self._accumulate(out, width, height)
        report = {}
        if cfg.refine_start < step <= cfg.refine_stop and step % cfg.refine_every == 0:
            report = self._refine(step, params, optimizers)
            self.state = DensifyState.zeros(len(params["means"]), self.device)
        if step <= cfg.refine_stop and step % cfg.reset_every == 0 and step > 0:
            self._reset_opacity(params, optimizers)
        return report

    def _accumulate(self, out, width, height):
        g = out.means2d.grad
        if g is None:
            return
        vis = out.visible
        scale = torch.tensor([width / 2.0, height / 2.0], device=g.device)  # pixels → NDC units, as the reference
        # dense ops, no boolean indexing: hidden Gaussians have zero gradient and add nothing
        self.state.grad2d += torch.where(vis, (g * scale).norm(dim=-1), 0.0)
        self.state.count += vis
        r = out.radii.max(dim=-1).values.float() / float(max(width, height))
        self.state.radii = torch.maximum(self.state.radii, r)

    def _refine(self, step, params, optimizers) -> dict:
        """Prune first (statistics index the current set), then clone small and split large
        Gaussians whose mean view-space gradient is high."""
        cfg, st = self.cfg, self.state
        grad = st.grad2d / st.count.clamp(min=1)
        frozen = self.tags >= 0
        keep = ~self._prune_mask(step, params) | frozen | (self.tags == HELD)
        n_pruned = int((~keep).sum())
        if n_pruned:
            ops.select(params, optimizers, keep)
            self.tags = self.tags[keep]
        high = grad[keep] > cfg.grow_grad2d
        max_scale = torch.exp(params["log_scales"].data).max(dim=-1).values
        small = max_scale <= cfg.grow_scale3d * self.extent
        room = max(0, cfg.max_gaussians - int((self.tags != HELD).sum()))  # held copies are another's
        frozen, held = self.tags >= 0, self.tags == HELD
        clone, split = high & (small | frozen) & ~held, high & ~small & ~frozen & ~held
        clone &= torch.cumsum(clone, 0) <= room
        split &= torch.cumsum(split, 0) <= max(0, room - int(clone.sum()))
        n_clone, n_split = int(clone.sum()), int(split.sum())
        self._clone(params, optimizers, clone)
        self._split(params, optimizers, torch.cat([split, torch.zeros(n_clone, dtype=torch.bool, device=split.device)]))
        return dict(cloned=n_clone, split=n_split, pruned=n_pruned)

    def _clone(self, params, optimizers, mask):
        if mask.any():
            ops.append(params, optimizers, {n: p.data[mask] for n, p in params.items()})
            self.tags = torch.cat([self.tags, self._untagged(int(mask.sum()))])

    def _split(self, params, optimizers, mask):
        """Each masked Gaussian → two, sampled from it, scales divided by 1.6 (reference)."""
        if not mask.any():
            return
        g = torch.Generator().manual_seed(int(mask.nonzero()[0]) + len(mask))
        scales = torch.exp(params["log_scales"].data[mask])
        R = quat_to_rotmat(params["quats"].data[mask])
        offsets = torch.randn(2, len(scales), 3, generator=g).to(scales.device) * scales  # same draw on any device
        new_means = (R @ offsets[..., None]).squeeze(-1) + params["means"].data[mask]
        rows = {n: p.data[mask].repeat(2, *[1] * (p.ndim - 1)) for n, p in params.items()}
        rows["means"] = new_means.reshape(-1, 3)
        rows["log_scales"] = torch.log(scales / 1.6).repeat(2, 1)
        ops.select(params, optimizers, ~mask)
        ops.append(params, optimizers, rows)
        self.tags = torch.cat([self.tags[~mask], self._untagged(2 * int(mask.sum()))])

    def _untagged(self, n: int) -> torch.Tensor:
        return torch.full((n,), -1, dtype=torch.long, device=self.tags.device)

    def _prune_mask(self, step, params) -> torch.Tensor:
        """[N] True for transparent Gaussians and, once opacity was reset, oversized ones."""
        cfg = self.cfg
        prune = torch.sigmoid(params["opacity_logits"].data) < cfg.prune_opacity
        if step > cfg.reset_every:
            big = torch.exp(params["log_scales"].data).max(dim=-1).values > cfg.prune_scale3d * self.extent
            prune |= big | (self.state.radii > cfg.prune_scale2d)
        return prune

    def _reset_opacity(self, params, optimizers):
        """Clamp opacities to 2 × the prune threshold (reference); their Adam state restarts."""
        cap = math.log(2 * self.cfg.prune_opacity / (1 - 2 * self.cfg.prune_opacity))
        ops.update_gaussians(
            params, optimizers,
            lambda n, p: torch.clamp(p, max=cap) if n == "opacity_logits" else p,
            lambda n, s: torch.zeros_like(s) if n == "opacity_logits" else s)
