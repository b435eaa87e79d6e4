"""Pose refinement in blockwise training (``--blocks K --refine-poses``).

Each block refines its own cameras (``splat.poses.CameraPoses``, one correction
δ = (ω, ν) per camera in that camera's frame, ν in units of the block's extent). A camera
seen by two or more blocks has one copy of δ per block; every ``--consensus-interval``
steps, and at the last step, the copies are replaced by their mean (in world units), so
the cameras shared by blocks agree when training ends — and through them the blocks'
frames are tied together (each block alone would drift by its own similarity). With
``--pose-focal`` the shared focal scale is averaged over all blocks the same way.

At the end every rank knows every training camera's refined pose (an all-reduce), so all
ranks derive the same gauge: the Sim3 that takes the refined centres back onto the initial
ones (``poses.gauge_to_initial``), applied to every block's Gaussians before they are
cropped and merged, and rank 0 writes ``OUT/cameras`` and ``OUT/poses.json`` as the single
trainer does.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.distributed as dist

from ..splat.poses import gauge_to_initial, se3_exp, se3_log


class PoseAgreement:
    """The cameras of this rank's blocks, and the collective that makes copies agree."""

    def __init__(self, block_cameras: list[np.ndarray], mine: dict, n_cameras: int, distributed: bool):
        """``block_cameras[b]``: the global training-camera indices of block b (all blocks);
        ``mine``: this rank's ``{block: Trainer}``; ``n_cameras``: training cameras in all."""
        self.cams = {b: np.asarray(block_cameras[b], int) for b in mine}
        self.trainers, self.n, self.distributed = mine, n_cameras, distributed
        count = np.zeros(n_cameras, int)
        for c in block_cameras:
            count[np.asarray(c, int)] += 1
        self.holders = torch.from_numpy(count).double()  # [C] blocks holding each camera
        self.shared = count >= 2  # [C] cameras held by two or more blocks
        self.n_blocks = len(block_cameras)

    def _sum(self, t: torch.Tensor) -> torch.Tensor:
        if self.distributed:
            dist.all_reduce(t)
        return t

    @torch.no_grad()
    def deltas(self) -> torch.Tensor:
        """``[C, 6]`` float64: each camera's correction (translation in world units), the mean
        over the blocks that hold it (every rank gets the same)."""
        total = torch.zeros(self.n, 6, dtype=torch.float64)
        for b, t in self.trainers.items():
            for i, c in enumerate(self.cams[b]):
                total[c] += t.poses.delta(i).double().cpu()
        return self._sum(total) / self.holders.clamp(min=1)[:, None]

    @staticmethod
    def _set(P, i: int, delta) -> None:
        """Camera ``i``'s correction in ``P`` set to ``delta [6]`` (translation in world units)."""
        d = torch.as_tensor(delta, dtype=torch.float64)
        P.rot[i].copy_(d[:3].to(P.rot[i]))
        P.trans[i].copy_((d[3:] / P.extent).to(P.trans[i]))

    @torch.no_grad()
    def recentre(self) -> None:
        """Each block's corrections with the block's drift removed: the Sim3 that takes its
        refined centres onto its initial ones (``gauge_to_initial``) applied to its cameras.
        The Gaussians are not moved; they follow within a few steps (the drift per round is
        small). Without this each block drifts by its own similarity and the copies of a
        shared camera, averaged across frames that disagree, pull every camera off."""
        for b, t in self.trainers.items():
            initial = t.initial_cameras()
            cams, _ = gauge_to_initial(t.refined_cameras(), initial)
            for i, d in enumerate(se3_log(cams @ np.linalg.inv(initial))):
                self._set(t.poses, i, d)

    @torch.no_grad()
    def agree(self) -> None:
        """Each block recentred, then every copy of a shared camera's correction set to the
        mean of the copies."""
        self.recentre()
        mean = self.deltas()
        focal = self._sum(torch.tensor([sum(float(t.poses.log_focal) for t in self.trainers.values())],
                                       dtype=torch.float64)) / self.n_blocks
        for b, t in self.trainers.items():
            P = t.poses
            for i, c in enumerate(self.cams[b]):
                if self.shared[c]:
                    self._set(P, i, mean[c])
            P.log_focal.copy_(focal[0].to(P.log_focal))

    def refined(self, initial: np.ndarray) -> np.ndarray:
        """Refined cam_from_world ``[C, 4, 4]`` of the ``initial [C, 4, 4]`` training cameras."""
        return se3_exp(self.deltas()).numpy() @ initial

    def focal_scale(self) -> float:
        return next(iter(self.trainers.values())).poses.focal_scale()
