"""The learned registration: attention over two fields' surface points → correspondences.

Input per field: its coarse surface points ``[N, 3]`` with normals, FPFH descriptors and
view-averaged colours (``classical.Cloud``). Each point's token is an MLP of features that
no rigid motion changes — the FPFH histogram, the colour, and the point's distance to the
cloud's centroid over the cloud's RMS radius — so the network needs no rotation
augmentation to be equivariant: positions enter only as weighted averages. Then ``layers``
blocks of self-attention (within a field) and cross-attention (between the fields); per
point an overlap logit and a soft assignment over the other field's points — a prior from
the distance between the classical descriptors (FPFH and colour) plus the attention's own
scores, gated — whose weighted average is the point's predicted position in the other
field. Both directions' predictions go, weighted by overlap × confidence, into one
Procrustes fit and into RANSAC; the candidates are judged as the classical path judges
its own (``classical.pick``), then ICP refines.

This replaces the 3D CNN over density grids that DReg-NeRF uses: a grid CNN has to learn
SO(3) equivariance from augmentation, which a CPU training budget does not buy; the grid
(``grid.py``) is kept for a later model. Weights: ``weights.pt`` beside this file, made by
``python -m core register-train`` (see ``train_model``). None ship yet: trained for 9 CPU
minutes the model scores below the classical path (README), so ``--method learned``
names the command that makes them instead of registering badly.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .train_config import WEIGHTS

MAX_POINTS = 512  # tokens per field (a deterministic subset of the coarse points when more)


@dataclass
class ModelConfig:
    dim: int = 64
    heads: int = 4
    layers: int = 3
    in_features: int = 33 + 3 + 1  # FPFH / 100, colour, radius ratio


class Block(nn.Module):
    """Self-attention in each field, then cross-attention to the other, then an MLP."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(3))

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``a [1, Na, D]``, ``b [1, Nb, D]`` → updated pair."""
        n0, n1, n2 = self.norms
        a = a + self.self_attn(n0(a), n0(a), n0(a))[0]
        b = b + self.self_attn(n0(b), n0(b), n0(b))[0]
        a2 = a + self.cross_attn(n1(a), n1(b), n1(b))[0]
        b2 = b + self.cross_attn(n1(b), n1(a), n1(a))[0]
        return a2 + self.mlp(n2(a2)), b2 + self.mlp(n2(b2))


class Matcher(nn.Module):
    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        d = cfg.dim
        self.embed = nn.Sequential(nn.Linear(cfg.in_features, d), nn.GELU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(Block(d, cfg.heads) for _ in range(cfg.layers))
        self.overlap = nn.Linear(d, 1)
        self.key = nn.Linear(d, d)
        self.log_temperature = nn.Parameter(torch.tensor(0.0))
        self.log_beta = nn.Parameter(torch.tensor(3.0))  # sharpness of the descriptor prior
        self.gate = nn.Parameter(torch.tensor(0.1))  # weight of the learned scores over the prior

    def forward(self, fa: torch.Tensor, fb: torch.Tensor):
        """Features ``fa [Na, F]``, ``fb [Nb, F]`` → overlap logits ``[Na]``, ``[Nb]`` and
        assignment logits ``[Na, Nb]`` (a → b; its transpose scores b → a)."""
        a, b = self.embed(fa)[None], self.embed(fb)[None]
        for blk in self.blocks:
            a, b = blk(a, b)
        a, b = a[0], b[0]
        learned = self.key(a) @ self.key(b).T / (self.cfg.dim ** 0.5) * torch.exp(self.log_temperature)
        prior = -torch.cdist(descriptor(fa), descriptor(fb)) ** 2 * torch.exp(self.log_beta)
        return self.overlap(a)[:, 0], self.overlap(b)[:, 0], prior + self.gate * learned


def descriptor(tokens: torch.Tensor) -> torch.Tensor:
    """The matching descriptor inside the tokens: FPFH / 100 and half the colour — the
    classical matcher's (``classical.descriptors``) up to a factor, so an untrained model
    starts from the classical nearest-neighbour matching and learns corrections to it."""
    return torch.cat([tokens[:, :33], 0.5 * tokens[:, 33:36]], dim=1)


def point_features(points: np.ndarray, features: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """``[N, 37]`` rigid-motion-invariant token features of a cloud (see the module doc)."""
    c = points.mean(0)
    r = np.linalg.norm(points - c, axis=1)
    rms = np.sqrt((r * r).mean()) + 1e-12
    return np.c_[features / 100.0, colors, r / rms].astype(np.float32)


def subset(n: int, seed: int = 0) -> np.ndarray:
    """The indices of at most ``MAX_POINTS`` of ``n`` points (deterministic)."""
    if n <= MAX_POINTS:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, MAX_POINTS, replace=False))


def save_model(model: Matcher, path: Path, meta: dict) -> None:
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    torch.save({"config": asdict(model.cfg), "state": state, "meta": meta}, path)


def load_model(path: Path | None = None) -> Matcher:
    """The shipped (or a given) model; ``TesseraError`` when the file is missing."""
    from ..errors import TesseraError

    path = WEIGHTS if path is None else path
    if not Path(path).is_file():
        raise TesseraError("no weights for the learned registration: run python -m core register-train "
                           "(or use --method fpfh)", path)
    blob = torch.load(path, weights_only=True)
    model = Matcher(ModelConfig(**blob["config"]))
    model.load_state_dict(blob["state"])
    return model.eval()


def predicted_matches(model: Matcher, pa: np.ndarray, fa: np.ndarray, pb: np.ndarray, fb: np.ndarray):
    """Both directions' predicted positions with weights: ``(src [M, 3], dst [M, 3], w [M])``
    — a's points with their positions in b, and b's predicted positions in a with b's points."""
    with torch.no_grad():
        oa, ob, s = model(torch.from_numpy(fa), torch.from_numpy(fb))
        pa_t, pb_t = torch.from_numpy(pa).float(), torch.from_numpy(pb).float()
        sa, sb = torch.softmax(s, dim=1), torch.softmax(s.T, dim=1)
        in_b, in_a = sa @ pb_t, sb @ pa_t  # [Na, 3], [Nb, 3]
        wa = torch.sigmoid(oa) * sa.max(1).values
        wb = torch.sigmoid(ob) * sb.max(1).values
    src = np.r_[pa, in_a.numpy()]
    dst = np.r_[in_b.numpy(), pb]
    return src, dst, np.r_[wa.numpy(), wb.numpy()].astype(np.float64)


def register_learned(model: Matcher, src, tgt, scale: bool, rng: np.random.Generator):
    """``classical.Estimate`` of two ``classical.Cloud``s through the model, then ICP."""
    from .classical import pick, refine
    from .ransac import ransac
    from .rigid import procrustes

    i, j = subset(len(src.coarse)), subset(len(tgt.coarse), 1)
    pa, pb = src.coarse[i], tgt.coarse[j]
    a, b, w = predicted_matches(model, pa, point_features(pa, src.features[i], src.colors[i]),
                                pb, point_features(pb, tgt.features[j], tgt.colors[j]))
    v = tgt.voxel
    candidates = [procrustes(a, b, w, scale)]
    top = np.flatnonzero(w >= np.quantile(w, 0.5))
    inliers = 0
    if len(top) >= 3:
        res = ransac(a, b, np.stack([top, top], axis=1), 1.5 * v, rng, scale=scale)
        candidates += res.candidates
        inliers = len(res.inliers)
    return refine(src, tgt, pick(candidates, src, tgt), scale, inliers, len(top))
